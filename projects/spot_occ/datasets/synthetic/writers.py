"""Write synthetic scenes in the real on-disk layouts (REFERENCE section 6).

nuScenes-Occupancy, under one data root::

    nuScenes-Occupancy/scene_{scene_token}/occupancy/{lidar_token}.npy   [z, y, x, label] rows
    samples/CAM_*/synthetic__CAM_*__{timestamp}.jpg
    samples/LIDAR_TOP/synthetic__LIDAR_TOP__{timestamp}.pcd.bin          float32 x y z i ring
    nuscenes_occ_infos_{split}.pkl    {'infos': [...], 'metadata': {'version': 'synthetic'}}

SemanticKITTI, under one data root::

    sequences/XX/calib.txt            P0..P3, Tr lines
    sequences/XX/image_2/NNNNNN.png
    sequences/XX/velodyne/NNNNNN.bin  float32 x y z intensity
    sequences/XX/voxels/NNNNNN.label  uint16 raw ids (learning_map_inv; 255 -> raw 1 outlier)
    sequences/XX/voxels/NNNNNN.invalid / .bin   bit-packed (MSB first) unseen / LiDAR input

The format details (row order, bit packing, raw ids) are delegated to :mod:`..io`.
"""
import hashlib
import os
import os.path as osp
import pickle
from typing import Dict, List

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..class_names import IGNORE_INDEX, KITTI_LEARNING_MAP_INV
from ..io import pack_bits, write_nuscenes_occupancy, write_semantickitti_prediction
from .calibration import kitti_projections
from .world import SyntheticScene

NUSCENES_INFO_NAME = 'nuscenes_occ_infos_{split}.pkl'
# Label noise (255) is stored as raw 1 ("outlier"), which learning_map sends to 0 -> ignored.
KITTI_GT_MAP_INV = {**KITTI_LEARNING_MAP_INV, IGNORE_INDEX: 1}


def sub_token(token: str, what: str) -> str:
    """A 32-hex token derived from ``token`` for a related record (lidar, scene, camera)."""
    return hashlib.md5(f'{token}/{what}'.encode()).hexdigest()


def quaternion_wxyz(matrix: np.ndarray) -> List[float]:
    """nuScenes-style [w, x, y, z] quaternion of the rotation part of a (4, 4) / (3, 3)."""
    x, y, z, w = Rotation.from_matrix(np.asarray(matrix)[:3, :3]).as_quat()
    return [float(w), float(x), float(y), float(z)]


def write_rgb(path: str, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB image (jpg quality 95 or png)."""
    os.makedirs(osp.dirname(path), exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if path.endswith('.jpg') else []
    if not cv2.imwrite(path, np.ascontiguousarray(image[..., ::-1]), params):
        raise OSError(f'synthetic/writers.py: could not write {path}')


def write_points(path: str, points: np.ndarray) -> None:
    """Write (P, F) points as raw float32 (``.bin`` / ``.pcd.bin``)."""
    os.makedirs(osp.dirname(path), exist_ok=True)
    points.astype(np.float32).tofile(path)


def write_nuscenes_scene(scene: SyntheticScene, data_root: str, timestamp: int) -> Dict:
    """Write one nuScenes-style sample (occupancy, images, LiDAR) and return its info.

    Args:
        scene (SyntheticScene): a ``'nuscenes'`` scene.
        data_root (str): output root; every path in the info is relative to it.
        timestamp (int): microseconds, used in file names and the info.

    Returns:
        dict: the mmdet3d 0.x / OpenOccupancy info of the sample.
    """
    if scene.profile.name != 'nuscenes':
        raise ValueError(f'synthetic/writers.py: expected a nuscenes scene, got '
                         f'{scene.profile.name!r}')
    token = scene.token
    lidar_token, scene_token = sub_token(token, 'LIDAR_TOP'), sub_token(token, 'scene')
    write_nuscenes_occupancy(
        osp.join(data_root, 'nuScenes-Occupancy', f'scene_{scene_token}', 'occupancy',
                 f'{lidar_token}.npy'), scene.labels)
    lidar_path = osp.join('samples', 'LIDAR_TOP', f'synthetic__LIDAR_TOP__{timestamp}.pcd.bin')
    write_points(osp.join(data_root, lidar_path), scene.points)
    identity = dict(
        ego2global_translation=[0.0, 0.0, 0.0], ego2global_rotation=[1.0, 0.0, 0.0, 0.0])
    cams = {}
    for cam, image in zip(scene.cameras, scene.images):
        data_path = osp.join('samples', cam.name, f'synthetic__{cam.name}__{timestamp}.jpg')
        write_rgb(osp.join(data_root, data_path), image)
        cam2ego = scene.lidar2ego @ cam.cam2lidar
        cams[cam.name] = dict(
            data_path=data_path,
            type=cam.name,
            sample_data_token=sub_token(token, cam.name),
            timestamp=timestamp,
            cam_intrinsic=cam.cam2img[:3, :3].copy(),
            sensor2lidar_rotation=cam.cam2lidar[:3, :3].copy(),
            sensor2lidar_translation=cam.cam2lidar[:3, 3].copy(),
            sensor2ego_rotation=quaternion_wxyz(cam2ego),
            sensor2ego_translation=cam2ego[:3, 3].tolist(),
            **identity)
    return dict(
        token=token,
        lidar_path=lidar_path,
        lidar_token=lidar_token,
        scene_token=scene_token,
        timestamp=timestamp,
        sweeps=[],
        cams=cams,
        lidar2ego_translation=scene.lidar2ego[:3, 3].tolist(),
        lidar2ego_rotation=quaternion_wxyz(scene.lidar2ego),
        **identity)


def write_nuscenes_infos(path: str, infos: List[Dict], metadata: Dict) -> None:
    """Write an info pkl ``{'infos': infos, 'metadata': {'version': 'synthetic', ...}}``."""
    os.makedirs(osp.dirname(osp.abspath(path)), exist_ok=True)
    with open(path, 'wb') as file:
        pickle.dump(dict(infos=infos, metadata=dict(version='synthetic', **metadata)), file)


def write_kitti_calib(path: str, img_size) -> None:
    """``calib.txt`` with P0..P3 (scaled to ``img_size``) and Tr, 12 values per line.

    A sequence has one calibration: an existing different file is an error.
    """
    lines = [
        f'{key}: ' + ' '.join(f'{v:.12e}' for v in mat.reshape(-1))
        for key, mat in kitti_projections(img_size).items()
    ]
    text = '\n'.join(lines) + '\n'
    if osp.isfile(path):
        with open(path) as file:
            if file.read() != text:
                raise ValueError(f'{path}: exists with another calibration (image size '
                                 f'{tuple(img_size)} differs from the sequence\'s)')
        return
    os.makedirs(osp.dirname(path), exist_ok=True)
    with open(path, 'w') as file:
        file.write(text)


def lidar_input_occupancy(scene: SyntheticScene) -> np.ndarray:
    """(X, Y, Z) bool voxels holding at least one LiDAR point (the SSC ``.bin`` input)."""
    occupancy = np.zeros(scene.grid.shape, bool)
    idx = scene.grid.point_to_index(scene.points[:, :3].astype(np.float64))
    keep = np.all((idx >= 0) & (idx < np.asarray(scene.grid.shape)), axis=1)
    occupancy[tuple(idx[keep].T)] = True
    return occupancy


def write_kitti_scene(scene: SyntheticScene, data_root: str, sequence: str, frame_id: str) -> None:
    """Write one SemanticKITTI frame (and the sequence's calib.txt).

    Invalid voxels are the ones no camera / LiDAR ray (aggregated sweeps included) entered.

    Args:
        scene (SyntheticScene): a ``'kitti'`` scene.
        data_root (str): output root holding ``sequences/``.
        sequence (str): two-digit sequence, e.g. ``'00'``.
        frame_id (str): six-digit frame id, e.g. ``'000000'``.
    """
    if scene.profile.name != 'kitti':
        raise ValueError(f'synthetic/writers.py: expected a kitti scene, got '
                         f'{scene.profile.name!r}')
    seq_dir = osp.join(data_root, 'sequences', sequence)
    write_kitti_calib(osp.join(seq_dir, 'calib.txt'), scene.cameras[0].img_size)
    write_rgb(osp.join(seq_dir, 'image_2', f'{frame_id}.png'), scene.images[0])
    write_points(osp.join(seq_dir, 'velodyne', f'{frame_id}.bin'), scene.points)
    voxels = osp.join(seq_dir, 'voxels', frame_id)
    write_semantickitti_prediction(f'{voxels}.label', scene.labels, KITTI_GT_MAP_INV)
    pack_bits(~scene.seen).tofile(f'{voxels}.invalid')
    pack_bits(lidar_input_occupancy(scene)).tofile(f'{voxels}.bin')
