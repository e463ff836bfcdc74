"""nuScenes-Occupancy info pkls, from the nuScenes json tables or an OpenOccupancy pkl.

The infos follow the mmdet3d 0.x layout read by :class:`NuScenesOccDataset` (docs/design.md
section 6), with paths relative to the nuScenes root. Only samples whose occupancy file
``{occ_path}/scene_{scene_token}/occupancy/{lidar_token}.npy`` exists are kept.
"""
import json
import os
import os.path as osp
from typing import Dict, List, Optional, Sequence

import mmengine
import numpy as np

from ..base_occ_dataset import load_info_file
from ..class_names import NUSCENES_CAMERAS
from ..io import CorruptFileError

_TABLES = ('sample', 'sample_data', 'calibrated_sensor', 'sensor', 'ego_pose', 'scene')
_CAMERA_KEYS = ('data_path', 'cam_intrinsic', 'sensor2lidar_rotation', 'sensor2lidar_translation')


def quaternion_to_matrix(quaternion: Sequence[float]) -> np.ndarray:
    """(3, 3) rotation of a unit quaternion ``[w, x, y, z]`` (the nuScenes order)."""
    w, x, y, z = np.asarray(quaternion, dtype=np.float64) / np.linalg.norm(quaternion)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pose_matrix(translation: Sequence[float], rotation: Sequence[float]) -> np.ndarray:
    """(4, 4) rigid transform from a translation and a ``[w, x, y, z]`` quaternion."""
    matrix = np.eye(4)
    matrix[:3, :3] = quaternion_to_matrix(rotation)
    matrix[:3, 3] = translation
    return matrix


def occupancy_file(occ_path: str, scene_token: str, lidar_token: str) -> str:
    """Path of the OpenOccupancy label file of one sample."""
    return osp.join(occ_path, f'scene_{scene_token}', 'occupancy', f'{lidar_token}.npy')


def _load_tables(table_dir: str) -> Dict[str, Dict[str, dict]]:
    tables = {}
    for name in _TABLES:
        path = osp.join(table_dir, f'{name}.json')
        if not osp.isfile(path):
            raise FileNotFoundError(f'{path}: nuScenes table not found')
        with open(path) as file:
            try:
                rows = json.load(file)
            except ValueError as err:  # UnicodeDecodeError included
                raise CorruptFileError(path, f'not a readable JSON table ({err})') from None
        try:
            tables[name] = {row['token']: row for row in rows}
        except (KeyError, TypeError) as err:
            raise CorruptFileError(path, f'expected a list of records with a "token" '
                                   f'({err!r})') from None
    return tables


def _sensor_record(tables: Dict, sample_data: dict) -> Dict:
    """Calibration and ego pose of one sample_data row, as mmdet3d 0.x info fields."""
    calib = tables['calibrated_sensor'][sample_data['calibrated_sensor_token']]
    pose = tables['ego_pose'][sample_data['ego_pose_token']]
    return dict(
        sensor2ego_translation=calib['translation'],
        sensor2ego_rotation=calib['rotation'],
        ego2global_translation=pose['translation'],
        ego2global_rotation=pose['rotation'],
        timestamp=sample_data['timestamp'],
        sample_data_token=sample_data['token'],
        camera_intrinsic=calib.get('camera_intrinsic'))


def _camera_info(record: Dict, lidar_record: Dict, data_path: str, channel: str) -> Dict:
    cam2global = (
        pose_matrix(record['ego2global_translation'], record['ego2global_rotation']) @ pose_matrix(
            record['sensor2ego_translation'], record['sensor2ego_rotation']))
    lidar2global = (
        pose_matrix(lidar_record['ego2global_translation'], lidar_record['ego2global_rotation'])
        @ pose_matrix(lidar_record['sensor2ego_translation'], lidar_record['sensor2ego_rotation']))
    cam2lidar = np.linalg.inv(lidar2global) @ cam2global  # (4, 4)
    info = {key: value for key, value in record.items() if key != 'camera_intrinsic'}
    info.update(
        data_path=data_path,
        type=channel,
        cam_intrinsic=np.asarray(record['camera_intrinsic'], dtype=np.float64),
        sensor2lidar_rotation=cam2lidar[:3, :3],
        sensor2lidar_translation=cam2lidar[:3, 3])
    return info


def _sample_info(tables: Dict, sample: dict, key_frames: Dict[str, dict]) -> Dict:
    missing = [ch for ch in ('LIDAR_TOP', ) + NUSCENES_CAMERAS if ch not in key_frames]
    if missing:
        raise ValueError(f'nuScenes sample {sample["token"]}: no key frame for {missing}')
    lidar = key_frames['LIDAR_TOP']
    lidar_record = _sensor_record(tables, lidar)
    cams = {
        ch:
        _camera_info(
            _sensor_record(tables, key_frames[ch]), lidar_record, key_frames[ch]['filename'], ch)
        for ch in NUSCENES_CAMERAS
    }
    return dict(
        token=sample['token'],
        timestamp=sample['timestamp'],
        scene_token=sample['scene_token'],
        scene_name=tables['scene'][sample['scene_token']]['name'],
        lidar_token=lidar['token'],
        lidar_path=lidar['filename'],
        lidar2ego_translation=lidar_record['sensor2ego_translation'],
        lidar2ego_rotation=lidar_record['sensor2ego_rotation'],
        ego2global_translation=lidar_record['ego2global_translation'],
        ego2global_rotation=lidar_record['ego2global_rotation'],
        cams=cams)


def _key_frames_by_sample(tables: Dict) -> Dict[str, Dict[str, dict]]:
    """sample token -> channel -> key-frame sample_data row."""
    by_sample = {}
    for row in tables['sample_data'].values():
        if row['is_key_frame']:
            sensor_token = tables['calibrated_sensor'][
                row['calibrated_sensor_token']]['sensor_token']
            channel = tables['sensor'][sensor_token]['channel']
            by_sample.setdefault(row['sample_token'], {})[channel] = row
    return by_sample


def _dump(infos: List[Dict], path: str, metainfo: Dict) -> str:
    os.makedirs(osp.dirname(osp.abspath(path)), exist_ok=True)
    mmengine.dump(dict(infos=infos, metainfo=metainfo), path)
    print(f'{len(infos)} samples -> {path}')
    return path


def create_nuscenes_occ_infos(root_path: str,
                              occ_path: str,
                              out_dir: str,
                              version: str = 'v1.0-trainval',
                              split_file: Optional[str] = None) -> Dict[str, str]:
    """Build info pkls from the json tables in ``{root_path}/{version}``.

    Args:
        root_path (str): nuScenes root.
        occ_path (str): nuScenes-Occupancy root.
        out_dir (str): output directory.
        version (str): table folder. Defaults to 'v1.0-trainval'.
        split_file (str, optional): json ``{split: [scene names]}``; one pkl per split
            ``nuscenes_occ_infos_{split}.pkl``. None writes all samples into
            ``nuscenes_occ_infos_{version}.pkl``. Defaults to None.

    Returns:
        dict[str, str]: split (or version) -> written pkl path.
    """
    tables = _load_tables(osp.join(root_path, version))
    key_frames = _key_frames_by_sample(tables)
    infos, num_without_occ = [], 0
    for sample in mmengine.track_iter_progress(list(tables['sample'].values())):
        info = _sample_info(tables, sample, key_frames.get(sample['token'], {}))
        if osp.isfile(occupancy_file(occ_path, info['scene_token'], info['lidar_token'])):
            infos.append(info)
        else:
            num_without_occ += 1
    print(f'dropped {num_without_occ} samples without an occupancy file')
    infos.sort(key=lambda info: (info['scene_name'], info['timestamp']))
    metainfo = dict(version=version, dataset='nuscenes-occupancy')
    return dump_splits(infos, osp.join(out_dir, 'nuscenes_occ_infos_{split}.pkl'), metainfo,
                       version, split_file)


def dump_splits(infos: List[Dict], path_pattern: str, metainfo: Dict, version: str,
                split_file: Optional[str]) -> Dict[str, str]:
    """Write ``infos`` into one pkl per split of ``split_file`` (by ``scene_name``), or all
    into one pkl named after ``version`` when it is None.

    Args:
        infos (list[dict]): the sample infos, each with ``scene_name``.
        path_pattern (str): output path with a ``{split}`` field.
        metainfo (dict): written beside the infos (plus ``split``).
        version (str): the table folder, the name of the all-samples pkl.
        split_file (str, optional): json ``{split: [scene names]}``.

    Returns:
        dict[str, str]: split (or version) -> written pkl path.
    """
    if split_file is None:
        return {version: _dump(infos, path_pattern.format(split=version), metainfo)}
    with open(split_file) as file:
        splits = json.load(file)
    written = {}
    for split, scene_names in splits.items():
        names = set(scene_names)
        written[split] = _dump([info for info in infos if info['scene_name'] in names],
                               path_pattern.format(split=split), dict(metainfo, split=split))
    return written


def relative_to_root(path: str) -> str:
    """Strip the root prefix of a nuScenes file path: ``.../samples/X/f`` -> ``samples/X/f``."""
    parts = osp.normpath(path).split(os.sep)
    for folder in ('samples', 'sweeps'):
        if folder in parts:
            return osp.join(*parts[parts.index(folder):])
    raise ValueError(f'{path}: not under a nuScenes samples/ or sweeps/ folder')


def _validate_openoccupancy_info(info: Dict, pkl_path: str, index: int) -> None:
    missing = [
        key for key in ('token', 'lidar_path', 'lidar_token', 'scene_token', 'cams')
        if key not in info
    ]
    if missing:
        raise CorruptFileError(pkl_path, f'info {index} lacks {missing}')
    for cam in NUSCENES_CAMERAS:
        if cam not in info['cams']:
            raise CorruptFileError(pkl_path, f'info {index} has no camera {cam}')
        cam_missing = [key for key in _CAMERA_KEYS if key not in info['cams'][cam]]
        if cam_missing:
            raise CorruptFileError(pkl_path, f'info {index} camera {cam} lacks {cam_missing}')


def convert_openoccupancy_infos(pkl_path: str, occ_path: str, out_dir: str) -> str:
    """Convert an OpenOccupancy info pkl: validate, make paths root-relative, keep labelled.

    Args:
        pkl_path (str): the released pkl (a dict with ``infos`` and ``metadata``).
        occ_path (str): nuScenes-Occupancy root (to check the label files exist).
        out_dir (str): output directory; the file keeps its base name.

    Returns:
        str: the written pkl path.
    """
    out_path = osp.join(out_dir, osp.basename(pkl_path))
    if osp.abspath(out_path) == osp.abspath(pkl_path):
        raise ValueError(f'{pkl_path}: the output would overwrite the input; pick another '
                         f'out_dir')
    raw_infos, metainfo = load_info_file(pkl_path)
    infos = []
    for index, info in enumerate(mmengine.track_iter_progress(list(raw_infos))):
        _validate_openoccupancy_info(info, pkl_path, index)
        if not osp.isfile(occupancy_file(occ_path, info['scene_token'], info['lidar_token'])):
            continue
        info = dict(info, lidar_path=relative_to_root(info['lidar_path']))
        info['cams'] = {
            cam: dict(cam_info, data_path=relative_to_root(cam_info['data_path']))
            for cam, cam_info in info['cams'].items()
        }
        infos.append(info)
    print(f'dropped {len(raw_infos) - len(infos)} samples without an occupancy file')
    metainfo.update(dataset='nuscenes-occupancy')
    return _dump(infos, out_path, metainfo)
