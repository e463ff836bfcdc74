"""Occ3D-nuScenes info pkls from the nuScenes json tables and the Occ3D ``gts/`` folder.

The infos follow the Occ3D challenge's layout that :class:`Occ3DNuScenesDataset` reads
(docs/design.md sec 10): the mmdet3d 0.x sample infos of :mod:`.nuscenes_occ_converter` (its
table reading: cameras with ``sensor2lidar_*``, ``lidar2ego_*`` and the ``ego2global_*`` of
every key frame, which the RayIoU origins are computed from) plus ``scene_name``, ``prev`` /
``next``, ``frame_idx`` (the sample's index in its scene) and ``occ_gt_path``
(``gts/{scene_name}/{token}/labels.npz``, relative to the folder holding ``gts/``). Only
samples whose ``labels.npz`` exists are kept; the pkls are ``occ_infos_temporal_{split}.pkl``.
"""
import os.path as osp
from typing import Dict, List, Optional

import mmengine

from ..occ3d_io import OCC3D_LABELS_NAME, occ3d_labels_path
from .nuscenes_occ_converter import _key_frames_by_sample, _load_tables, _sample_info, dump_splits

OCC3D_INFO_PATTERN = 'occ_infos_temporal_{split}.pkl'


def number_frames(infos: List[Dict]) -> List[Dict]:
    """Sort ``infos`` by scene and time and set each one's ``frame_idx`` within its scene."""
    infos.sort(key=lambda info: (info['scene_name'], info['timestamp']))
    for index, info in enumerate(infos):
        same_scene = index and infos[index - 1]['scene_name'] == info['scene_name']
        info['frame_idx'] = infos[index - 1]['frame_idx'] + 1 if same_scene else 0
    return infos


def create_occ3d_infos(root_path: str,
                       occ_path: str,
                       out_dir: str,
                       version: str = 'v1.0-trainval',
                       split_file: Optional[str] = None) -> Dict[str, str]:
    """Build Occ3D info pkls from the json tables in ``{root_path}/{version}``.

    Args:
        root_path (str): nuScenes root.
        occ_path (str): the Occ3D ``gts`` folder (``{scene_name}/{token}/labels.npz``).
        out_dir (str): output directory.
        version (str): table folder. Defaults to 'v1.0-trainval'.
        split_file (str, optional): json ``{split: [scene names]}``; one pkl per split
            ``occ_infos_temporal_{split}.pkl``. None writes all samples into
            ``occ_infos_temporal_{version}.pkl``. Defaults to None.

    Returns:
        dict[str, str]: split (or version) -> written pkl path.
    """
    tables = _load_tables(osp.join(root_path, version))
    key_frames = _key_frames_by_sample(tables)
    gts_name = osp.basename(osp.normpath(occ_path))
    infos, num_without_labels = [], 0
    for sample in mmengine.track_iter_progress(list(tables['sample'].values())):
        info = _sample_info(tables, sample, key_frames.get(sample['token'], {}))
        scene_name, token = info['scene_name'], info['token']
        if not osp.isfile(occ3d_labels_path(occ_path, scene_name, token)):
            num_without_labels += 1
            continue
        info.update(
            prev=sample.get('prev', ''),
            next=sample.get('next', ''),
            sweeps=[],
            occ_gt_path=osp.join(gts_name, scene_name, token, OCC3D_LABELS_NAME))
        infos.append(info)
    print(f'dropped {num_without_labels} samples without an Occ3D {OCC3D_LABELS_NAME} under '
          f'{occ_path}')
    metainfo = dict(version=version, dataset='occ3d-nuscenes')
    return dump_splits(
        number_frames(infos), osp.join(out_dir, OCC3D_INFO_PATTERN), metainfo, version, split_file)
