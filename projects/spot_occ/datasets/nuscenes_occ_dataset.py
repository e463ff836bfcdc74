"""nuScenes-Occupancy (OpenOccupancy) dataset.

Glossary: N cameras (6).
"""
import os.path as osp
from typing import Dict, List, Sequence, Tuple

import numpy as np
from mmdet3d.registry import DATASETS

from .base_occ_dataset import BaseOccDataset
from .calibration_checks import as_matrix, check_intrinsics, check_rigid
from .class_names import NUSCENES_CAMERAS, NUSCENES_OCC_CLASSES

_SAMPLE_KEYS = ('token', 'lidar_path', 'lidar_token', 'scene_token', 'cams')
_CAMERA_KEYS = ('data_path', 'cam_intrinsic', 'sensor2lidar_rotation', 'sensor2lidar_translation')


def camera_matrices(intrinsic: np.ndarray, rotation: np.ndarray,
                    translation: np.ndarray) -> Dict[str, np.ndarray]:
    """``cam2img``, ``cam2lidar`` and ``lidar2img`` (4, 4) of one camera.

    Args:
        intrinsic (np.ndarray): (3, 3) camera intrinsics.
        rotation (np.ndarray): (3, 3) camera -> lidar rotation.
        translation (np.ndarray): (3,) camera -> lidar translation.

    Returns:
        dict[str, np.ndarray]: the three (4, 4) float64 matrices.
    """
    cam2img = np.eye(4)
    cam2img[:3, :3] = intrinsic
    cam2lidar = np.eye(4)
    cam2lidar[:3, :3] = rotation
    cam2lidar[:3, 3] = np.reshape(translation, 3)
    return dict(cam2img=cam2img, cam2lidar=cam2lidar, lidar2img=cam2img @ np.linalg.inv(cam2lidar))


@DATASETS.register_module()
class NuScenesOccDataset(BaseOccDataset):
    """nuScenes samples with OpenOccupancy labels, from an mmdet3d 0.x style info pkl.

    Each info needs ``token``, ``lidar_path``, ``lidar_token``, ``scene_token`` and ``cams``
    (per camera ``data_path``, ``cam_intrinsic``, ``sensor2lidar_rotation``,
    ``sensor2lidar_translation``). Image and LiDAR paths are joined to ``data_root``; the
    occupancy file is ``{occ_root}/scene_{scene_token}/occupancy/{lidar_token}.npy``
    (``occ_root`` is used as given, not joined to ``data_root``).

    Each data info holds ``token``, ``img_paths`` (N), ``cam_names``, ``cam2img``,
    ``cam2lidar``, ``lidar2img`` (N, 4, 4) float32, ``bda_matrix`` (4, 4) identity,
    ``lidar_path`` and ``occ_path`` (None when ``with_occ`` is False). An info that lacks a key
    or holds a non-finite, singular or non-rigid camera matrix raises
    :class:`.io.CorruptFileError` naming the pkl, the sample and the camera.

    Args:
        ann_file (str): the info pkl, relative to ``data_root`` unless absolute.
        data_root (str): the nuScenes root. Defaults to 'data/nuscenes'.
        occ_root (str): the nuScenes-Occupancy root. Defaults to 'data/nuScenes-Occupancy'.
        cameras (Sequence[str]): camera order. Defaults to NUSCENES_CAMERAS.
        with_occ (bool): whether samples carry ``occ_path``. Defaults to True.
        **kwargs: the arguments of :class:`BaseOccDataset`.
    """

    METAINFO = dict(classes=NUSCENES_OCC_CLASSES)

    def __init__(self,
                 *,
                 ann_file: str,
                 data_root: str = 'data/nuscenes',
                 occ_root: str = 'data/nuScenes-Occupancy',
                 cameras: Sequence[str] = NUSCENES_CAMERAS,
                 with_occ: bool = True,
                 **kwargs) -> None:
        self.occ_root = occ_root
        self.cameras = tuple(cameras)
        self.with_occ = with_occ
        super().__init__(ann_file=ann_file, data_root=data_root, **kwargs)

    @staticmethod
    def _require(info: Dict, keys: Sequence[str], where: str) -> None:
        if not isinstance(info, dict):
            raise ValueError(f'{where} is a {type(info).__name__}, not a dict')
        missing = [key for key in keys if key not in info]
        if missing:
            raise ValueError(f'{where} lacks {missing}')

    @staticmethod
    def _camera(cam_info: Dict, where: str) -> Dict[str, np.ndarray]:
        """Checked :func:`camera_matrices` of one camera info."""
        intrinsic = check_intrinsics(
            as_matrix(cam_info['cam_intrinsic'], f'{where} cam_intrinsic', [(3, 3)]),
            f'{where} cam_intrinsic')
        rotation = check_rigid(
            as_matrix(cam_info['sensor2lidar_rotation'], f'{where} sensor2lidar_rotation',
                      [(3, 3)]), f'{where} sensor2lidar_rotation')
        translation = as_matrix(cam_info['sensor2lidar_translation'],
                                f'{where} sensor2lidar_translation', [(3, ), (3, 1)])
        return camera_matrices(intrinsic, rotation, translation)

    def _cameras(self, info: Dict, token: str) -> Tuple[List[str], Dict[str, np.ndarray]]:
        """The ``data_path`` of every camera of ``self.cameras`` (as the info holds it) and the
        checked ``cam2img``, ``cam2lidar``, ``lidar2img`` (N, 4, 4) float64."""
        matrices = {key: [] for key in ('cam2img', 'cam2lidar', 'lidar2img')}
        data_paths = []
        for cam in self.cameras:
            if cam not in info['cams']:
                raise ValueError(f'token {token} has no camera {cam}')
            cam_info = info['cams'][cam]
            self._require(cam_info, _CAMERA_KEYS, f'token {token} camera {cam}')
            data_paths.append(cam_info['data_path'])
            cam_matrices = self._camera(cam_info, f'token {token} camera {cam}')
            for key, value in cam_matrices.items():
                matrices[key].append(value)
        return data_paths, {key: np.stack(value) for key, value in matrices.items()}

    def parse_data_info(self, info: Dict) -> Dict:
        token = info.get('token', '?')
        self._require(info, _SAMPLE_KEYS, f'token {token}')
        data_paths, matrices = self._cameras(info, token)
        img_paths = [osp.join(self.data_root, path) for path in data_paths]
        occ_path = None
        if self.with_occ:
            occ_path = osp.join(self.occ_root, f'scene_{info["scene_token"]}', 'occupancy',
                                f'{info["lidar_token"]}.npy')
        return dict(
            token=token,
            img_paths=img_paths,
            cam_names=list(self.cameras),
            lidar_path=osp.join(self.data_root, info['lidar_path']),
            occ_path=occ_path,
            bda_matrix=np.eye(4, dtype=np.float32),
            **{
                key: value.astype(np.float32)
                for key, value in matrices.items()
            })
