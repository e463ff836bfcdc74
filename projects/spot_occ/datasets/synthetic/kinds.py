"""Semantic kinds of the synthetic world and how each dataset labels them.

The generator places objects of a dataset-independent *kind* (``'road'``, ``'trunk'``,
``'bicyclist'`` ...). A :class:`DatasetProfile` maps every kind to a class name of the target
dataset (nuScenes-Occupancy, SemanticKITTI SSC or Occ3D-nuScenes), fixes the occupancy range, the
default grid, the frame of the grid (the LiDAR frame, or the ego frame for Occ3D), the ego
geometry (ground height in that frame, the direction the ego drives along), the sensor rig and
the LiDAR pattern. A kind the dataset has no class for (``traffic_cone`` in SemanticKITTI) is simply
not generated for it.

Class indices: 0 = empty, 1..C-1 = classes (``class_names``, index = position, from
:mod:`..class_names`), 255 = ignored.
"""
from dataclasses import dataclass, field
from typing import Dict, Tuple

import numpy as np

from ..class_names import KITTI_OCC_CLASSES, NUSCENES_OCC_CLASSES, OCC3D_TRAIN_CLASSES

# kind -> (RGB base colour, LiDAR reflectivity in [0, 1]).
KIND_APPEARANCE: Dict[str, Tuple[Tuple[int, int, int], float]] = {
    'road': ((70, 70, 76), 0.08),
    'parking': ((105, 95, 110), 0.10),
    'median': ((150, 120, 70), 0.20),
    'sidewalk': ((175, 170, 160), 0.25),
    'terrain': ((120, 140, 60), 0.30),
    'building': ((170, 110, 80), 0.35),
    'fence': ((200, 190, 120), 0.40),
    'vegetation': ((40, 120, 40), 0.45),
    'trunk': ((100, 65, 35), 0.30),
    'pole': ((210, 210, 220), 0.60),
    'traffic_sign': ((230, 40, 40), 0.95),
    'barrier': ((240, 150, 20), 0.70),
    'traffic_cone': ((255, 90, 0), 0.80),
    'car': ((30, 60, 200), 0.55),
    'truck': ((230, 230, 60), 0.50),
    'bus': ((200, 40, 140), 0.50),
    'trailer': ((130, 200, 230), 0.45),
    'construction_vehicle': ((250, 200, 0), 0.50),
    'bicycle': ((60, 220, 200), 0.40),
    'motorcycle': ((120, 40, 230), 0.45),
    'bicyclist': ((240, 120, 200), 0.35),
    'motorcyclist': ((170, 30, 60), 0.35),
    'pedestrian': ((250, 50, 120), 0.30),
}
KINDS = tuple(KIND_APPEARANCE)

_NUSCENES_KIND_TO_CLASS = {
    'road': 'driveable_surface',
    'parking': 'driveable_surface',
    'median': 'other_flat',
    'sidewalk': 'sidewalk',
    'terrain': 'terrain',
    'building': 'manmade',
    'fence': 'manmade',
    'vegetation': 'vegetation',
    'trunk': 'vegetation',
    'pole': 'manmade',
    'traffic_sign': 'manmade',
    'barrier': 'barrier',
    'traffic_cone': 'traffic_cone',
    'car': 'car',
    'truck': 'truck',
    'bus': 'bus',
    'trailer': 'trailer',
    'construction_vehicle': 'construction_vehicle',
    'bicycle': 'bicycle',
    'motorcycle': 'motorcycle',
    'bicyclist': 'bicycle',
    'motorcyclist': 'motorcycle',
    'pedestrian': 'pedestrian'
}

_KITTI_KIND_TO_CLASS = {
    'road': 'road',
    'parking': 'parking',
    'median': 'other-ground',
    'sidewalk': 'sidewalk',
    'terrain': 'terrain',
    'building': 'building',
    'fence': 'fence',
    'vegetation': 'vegetation',
    'trunk': 'trunk',
    'pole': 'pole',
    'traffic_sign': 'traffic-sign',
    'barrier': 'fence',
    'car': 'car',
    'truck': 'truck',
    'bus': 'other-vehicle',
    'trailer': 'other-vehicle',
    'construction_vehicle': 'other-vehicle',
    'bicycle': 'bicycle',
    'motorcycle': 'motorcycle',
    'bicyclist': 'bicyclist',
    'motorcyclist': 'motorcyclist',
    'pedestrian': 'person'
}


@dataclass(frozen=True)
class DatasetProfile:
    """Everything dataset-specific about a synthetic scene.

    Args:
        name (str): ``'nuscenes'``, ``'kitti'`` or ``'occ3d'``.
        class_names (tuple[str]): class names, index = class id, 0 = empty.
        kind_to_class (dict[str, str]): kind -> class name; kinds missing here are not generated.
        point_cloud_range (tuple[float]): ``(x0, y0, z0, x1, y1, z1)`` of the grid, in ``frame``.
        default_grid_size (tuple[int, int, int]): demo grid ``(X, Y, Z)``.
        default_img_size (tuple[int, int]): demo image ``(H, W)``.
        ground_z (float): height of the road surface in ``frame`` (m).
        forward_yaw (float): yaw (rad) of the ego's driving direction in ``frame``.
        lidar_elevation_deg (tuple[float, float]): lowest and highest beam elevation.
        lidar_num_beams (int): beams of the spinning LiDAR.
        lidar_intensity_scale (float): intensity range maximum (255 nuScenes, 1 KITTI).
        street_s_range (tuple[float, float]): along-street interval (m) inside the grid where the
            guaranteed objects of every kind are placed.
        aggregate_sweeps (int): extra LiDAR sweeps from poses ahead along the street that count
            towards :attr:`SyntheticScene.seen` (SemanticKITTI labels come from aggregated
            future scans; unseen voxels are its ``invalid`` ones).
        frame (str): frame of the grid, the primitives and the cameras: ``'lidar'``
            (nuScenes-Occupancy, SemanticKITTI) or ``'ego'`` (Occ3D, docs/design.md sec 10; the
            LiDAR then stands at ``lidar2ego``). Defaults to ``'lidar'``.
        rig (str): the sensor rig, ``'nuscenes'`` (6 cameras, LiDAR points ``x y z i ring``)
            or ``'kitti'`` (image_2, ``x y z i``). Defaults to ``'nuscenes'``.
    """

    name: str
    class_names: Tuple[str, ...]
    kind_to_class: Dict[str, str]
    point_cloud_range: Tuple[float, ...]
    default_grid_size: Tuple[int, int, int]
    default_img_size: Tuple[int, int]
    ground_z: float
    forward_yaw: float
    lidar_elevation_deg: Tuple[float, float]
    lidar_num_beams: int
    lidar_intensity_scale: float
    street_s_range: Tuple[float, float]
    aggregate_sweeps: int
    frame: str = 'lidar'
    rig: str = 'nuscenes'
    kind_ids: Dict[str, int] = field(init=False)

    def __post_init__(self) -> None:
        unknown = set(self.kind_to_class) - set(KINDS)
        missing = set(self.kind_to_class.values()) - set(self.class_names[1:])
        if unknown or missing:
            raise ValueError(f'synthetic/kinds.py: profile {self.name!r} has unknown kinds '
                             f'{sorted(unknown)} or class names {sorted(missing)}')
        if self.frame not in ('lidar', 'ego') or self.rig not in ('nuscenes', 'kitti'):
            raise ValueError(
                f'synthetic/kinds.py: profile {self.name!r} has frame '
                f'{self.frame!r} (lidar / ego) and rig {self.rig!r} (nuscenes / kitti)')
        ids = {k: self.class_names.index(c) for k, c in self.kind_to_class.items()}
        object.__setattr__(self, 'kind_ids', ids)

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def allows(self, kind: str) -> bool:
        """Whether objects of ``kind`` are generated for this dataset."""
        return kind in self.kind_to_class

    def class_colors(self) -> np.ndarray:
        """(C, 3) uint8 one colour per class (of its first kind), for histograms and previews."""
        colors = np.zeros((self.num_classes, 3), np.uint8)
        for kind in reversed(KINDS):
            if kind in self.kind_ids:
                colors[self.kind_ids[kind]] = KIND_APPEARANCE[kind][0]
        return colors


NUSCENES_PROFILE = DatasetProfile(
    name='nuscenes',
    class_names=NUSCENES_OCC_CLASSES,
    kind_to_class=_NUSCENES_KIND_TO_CLASS,
    point_cloud_range=(-51.2, -51.2, -5.0, 51.2, 51.2, 3.0),
    default_grid_size=(128, 128, 16),
    default_img_size=(128, 352),
    ground_z=-1.84,
    forward_yaw=np.pi / 2,
    lidar_elevation_deg=(-30.67, 10.67),
    lidar_num_beams=32,
    lidar_intensity_scale=255.0,
    street_s_range=(-40.0, 40.0),
    aggregate_sweeps=0)

KITTI_PROFILE = DatasetProfile(
    name='kitti',
    class_names=KITTI_OCC_CLASSES,
    kind_to_class=_KITTI_KIND_TO_CLASS,
    point_cloud_range=(0.0, -25.6, -2.0, 51.2, 25.6, 4.4),
    default_grid_size=(128, 128, 16),
    default_img_size=(128, 416),
    ground_z=-1.73,
    forward_yaw=0.0,
    lidar_elevation_deg=(-24.8, 2.0),
    lidar_num_beams=64,
    lidar_intensity_scale=1.0,
    street_s_range=(4.0, 50.0),
    aggregate_sweeps=8,
    rig='kitti')

# Occ3D-nuScenes: the nuScenes world and rig, its grid in the ego frame (origin on the ground
# under the rear axle, x forward), 0.4 m voxels. Its train ids (OCC3D_TRAIN_CLASSES) add
# "others" (17), which no kind generates; the Occ3D writer stores the label noise as "others".
OCC3D_PROFILE = DatasetProfile(
    name='occ3d',
    class_names=OCC3D_TRAIN_CLASSES,
    kind_to_class=_NUSCENES_KIND_TO_CLASS,
    point_cloud_range=(-40.0, -40.0, -1.0, 40.0, 40.0, 5.4),
    default_grid_size=(200, 200, 16),
    default_img_size=(128, 352),
    ground_z=0.0,
    forward_yaw=0.0,
    lidar_elevation_deg=(-30.67, 10.67),
    lidar_num_beams=32,
    lidar_intensity_scale=255.0,
    street_s_range=(-38.0, 38.0),  # guaranteed objects inside the +-40 m grid
    aggregate_sweeps=0,
    frame='ego')

PROFILES = {'nuscenes': NUSCENES_PROFILE, 'kitti': KITTI_PROFILE, 'occ3d': OCC3D_PROFILE}


def get_profile(name: str) -> DatasetProfile:
    """The profile called ``name`` (``'nuscenes'``, ``'kitti'`` or ``'occ3d'``)."""
    if name not in PROFILES:
        raise ValueError(f'synthetic/kinds.py: unknown dataset {name!r}, '
                         f'expected one of {sorted(PROFILES)}')
    return PROFILES[name]
