"""Real sensor calibrations, scaled to the synthetic image size.

The numbers are those of the real samples in ``tests/data/real_samples`` (the first
nuScenes sample of ``nuscenes/nus_info.pkl``: ``cam2img``, ``cam2ego``, ``lidar2ego``; KITTI
frame 000000: ``CAM0..3 cam2img`` and ``lidar2cam`` of ``kitti/kitti_infos_train.pkl``, equal to
``training/calib/000000.pkl``), stored here so the generator needs no data files; a test checks
them against the files. The nuScenes ``cam2lidar`` is ``inv(lidar2ego) @ cam2ego`` (the fixture's
own ``lidar2cam`` has a broken translation).

Resizing keeps the aspect ratio: the source image is scaled by ``W / W_src`` and its top is
cropped (or padded) to ``H`` rows, as the real test pipeline does (resize, bottom crop).

Glossary: N cameras, (H, W) image size.
"""
from dataclasses import dataclass
from typing import Dict, List, Tuple

import numpy as np
from scipy.spatial.transform import Rotation

NUSCENES_SOURCE_SIZE = (900, 1600)  # (H, W)
KITTI_SOURCE_SIZE = (370, 1224)
NUSCENES_LIDAR2EGO = ((0.707796, -0.006492, 0.010646, -0.706307), (0.943713, 0.0, 1.84023))
# camera -> ((fx, fy, cx, cy), cam2ego quaternion (w, x, y, z), cam2ego translation)
NUSCENES_CAMERAS = {
    'CAM_FRONT': ((1266.4172, 1266.4172, 816.267, 491.5071),
                  (-0.499802, 0.503032, -0.49978, 0.497371), (1.700791, 0.015946, 1.510958)),
    'CAM_FRONT_RIGHT':
    ((1260.8474, 1260.8474, 807.9682, 495.3344), (0.206035, -0.202694, 0.682451, -0.671361),
     (1.550848, -0.493405, 1.495748)),
    'CAM_FRONT_LEFT': ((1272.5979, 1272.5979, 826.6155, 479.7517),
                       (0.675727, -0.673627, 0.21214, -0.211228), (1.523878, 0.494631, 1.509328)),
    'CAM_BACK': ((809.221, 809.221, 829.2196, 481.7784), (0.503787, -0.497402, -0.494185, 0.50455),
                 (0.028326, 0.003451, 1.579103)),
    'CAM_BACK_LEFT': ((1256.7415, 1256.7415, 792.1126, 492.7757),
                      (-0.692419, 0.703162, 0.116483, -0.112033), (1.035691, 0.484795, 1.59097)),
    'CAM_BACK_RIGHT': ((1259.5137, 1259.5137, 807.2529, 501.1958),
                       (-0.12281, 0.132401, 0.700431, -0.690496), (1.014878, -0.480568, 1.562395)),
}
# KITTI projection matrices P0..P3 (3x4, rectified) and Tr (velodyne -> rectified cam 0).
KITTI_P = {
    'P0': ((707.0493, 0.0, 604.0814, 0.0), (0.0, 707.0493, 180.5066, 0.0), (0.0, 0.0, 1.0, 0.0)),
    'P1':
    ((707.0493, 0.0, 604.0814, -379.7842), (0.0, 707.0493, 180.5066, 0.0), (0.0, 0.0, 1.0, 0.0)),
    'P2': ((707.0493, 0.0, 604.0814, 45.75831), (0.0, 707.0493, 180.5066, -0.3454157),
           (0.0, 0.0, 1.0, 0.004981016)),
    'P3': ((707.0493, 0.0, 604.0814, -334.1081), (0.0, 707.0493, 180.5066, 2.33066), (0.0, 0.0, 1.0,
                                                                                      0.003201153)),
}
KITTI_TR = ((-0.0015960992313921452, -0.9999162554740906, -0.012840436771512032,
             -0.022366708144545555), (-0.00527064548805356, 0.012848696671426296,
                                      -0.9999035596847534, -0.05967890843749046),
            (0.9999848008155823, -0.0015282672829926014, -0.005290712229907513,
             -0.33254900574684143))


@dataclass(frozen=True)
class Camera:
    """One pinhole camera of the rig.

    Args:
        name (str): ``CAM_FRONT`` ... or ``image_2``.
        cam2img (np.ndarray): (4, 4) intrinsics padded to 4x4 (KITTI P2 keeps its translation).
        cam2lidar (np.ndarray): (4, 4) camera -> the scene frame: the lidar frame, or the ego
            frame of an Occ3D scene (``DatasetProfile.frame``).
        img_size (tuple[int, int]): (H, W).
    """

    name: str
    cam2img: np.ndarray
    cam2lidar: np.ndarray
    img_size: Tuple[int, int]

    @property
    def lidar2img(self) -> np.ndarray:
        """(4, 4) ``cam2img @ inv(cam2lidar)``."""
        return self.cam2img @ np.linalg.inv(self.cam2lidar)


def pose_matrix(quaternion_wxyz, translation) -> np.ndarray:
    """(4, 4) rigid transform from a (w, x, y, z) quaternion and a translation."""
    w, x, y, z = quaternion_wxyz
    mat = np.eye(4)
    mat[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    mat[:3, 3] = translation
    return mat


def scale_crop_cam_matrix(source_size: Tuple[int, int], img_size: Tuple[int, int]) -> np.ndarray:
    """(4, 4) left factor of ``cam2img``: scale by ``W / W_src``, crop the top to ``H`` rows.

    It acts on projective pixels ``[u * d, v * d, d, 1]``, so the row shift sits in column 2.
    """
    scale = img_size[1] / source_size[1]
    mat = np.eye(4)
    mat[0, 0] = mat[1, 1] = scale
    mat[1, 2] = img_size[0] - scale * source_size[0]
    return mat


def nuscenes_lidar2ego() -> np.ndarray:
    """(4, 4) the real nuScenes LiDAR -> ego transform."""
    return pose_matrix(*NUSCENES_LIDAR2EGO)


def nuscenes_cameras(img_size: Tuple[int, int], frame: str = 'lidar') -> List[Camera]:
    """The 6 surround cameras, intrinsics scaled to ``img_size``.

    Args:
        img_size (tuple[int, int]): (H, W).
        frame (str): frame of the poses (``Camera.cam2lidar``): ``'lidar'``, or ``'ego'``
            (the grid frame of Occ3D). Defaults to ``'lidar'``.
    """
    if frame not in ('lidar', 'ego'):
        raise ValueError(f'synthetic/calibration.py: frame must be lidar or ego, got {frame!r}')
    ego2lidar = np.linalg.inv(nuscenes_lidar2ego()) if frame == 'lidar' else np.eye(4)
    resize = scale_crop_cam_matrix(NUSCENES_SOURCE_SIZE, img_size)
    cameras = []
    for name, ((fx, fy, cx, cy), quat, trans) in NUSCENES_CAMERAS.items():
        cam2img = np.eye(4)
        cam2img[:3, :3] = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
        cameras.append(
            Camera(name, resize @ cam2img, ego2lidar @ pose_matrix(quat, trans), tuple(img_size)))
    return cameras


def kitti_projections(img_size: Tuple[int, int]) -> Dict[str, np.ndarray]:
    """P0..P3 (3, 4) scaled to ``img_size`` and Tr (3, 4), as written to ``calib.txt``."""
    resize = scale_crop_cam_matrix(KITTI_SOURCE_SIZE, img_size)[:3, :3]
    mats = {k: resize @ np.asarray(p) for k, p in KITTI_P.items()}
    mats['Tr'] = np.asarray(KITTI_TR)
    return mats


def kitti_cameras(img_size: Tuple[int, int]) -> List[Camera]:
    """The left colour camera (image_2): cam2img = P2 as 4x4, cam2lidar = inv(Tr)."""
    mats = kitti_projections(img_size)
    cam2img, lidar2cam = np.eye(4), np.eye(4)
    cam2img[:3], lidar2cam[:3] = mats['P2'], mats['Tr']
    return [Camera('image_2', cam2img, np.linalg.inv(lidar2cam), tuple(img_size))]
