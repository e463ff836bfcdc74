"""Class names, label maps and class weights of the two occupancy benchmarks.

Label convention of every dense grid in this package: 0 = empty, 1..C-1 = classes,
255 = ignored (docs/design.md sections 1, 4, 6).
"""
from typing import Dict, Tuple

IGNORE_INDEX = 255

NUSCENES_OCC_CLASSES: Tuple[str,
                            ...] = ('empty', 'barrier', 'bicycle', 'bus', 'car',
                                    'construction_vehicle', 'motorcycle', 'pedestrian',
                                    'traffic_cone', 'trailer', 'truck', 'driveable_surface',
                                    'other_flat', 'sidewalk', 'terrain', 'manmade', 'vegetation')

# Cameras of a nuScenes sample, in the order every (N, ...) array of this package uses.
NUSCENES_CAMERAS: Tuple[str, ...] = ('CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT', 'CAM_BACK',
                                     'CAM_BACK_LEFT', 'CAM_BACK_RIGHT')

KITTI_OCC_CLASSES: Tuple[str,
                         ...] = ('empty', 'car', 'bicycle', 'motorcycle', 'truck', 'other-vehicle',
                                 'person', 'bicyclist', 'motorcyclist', 'road', 'parking',
                                 'sidewalk', 'other-ground', 'building', 'fence', 'vegetation',
                                 'trunk', 'terrain', 'pole', 'traffic-sign')

# Raw SemanticKITTI ids -> train ids. Raw ids mapping to 0 (except raw 0 itself) are ignored.
KITTI_LEARNING_MAP: Dict[int, int] = {
    0: 0,
    1: 0,
    10: 1,
    11: 2,
    13: 5,
    15: 3,
    16: 5,
    18: 4,
    20: 5,
    30: 6,
    31: 7,
    32: 8,
    40: 9,
    44: 10,
    48: 11,
    49: 12,
    50: 13,
    51: 14,
    52: 0,
    60: 9,
    70: 15,
    71: 16,
    72: 17,
    80: 18,
    81: 19,
    99: 0,
    252: 1,
    253: 7,
    254: 6,
    255: 8,
    256: 5,
    257: 5,
    258: 4,
    259: 5
}

# Train ids -> raw ids, for benchmark submissions.
KITTI_LEARNING_MAP_INV: Dict[int, int] = {
    0: 0,
    1: 10,
    2: 11,
    3: 15,
    4: 18,
    5: 20,
    6: 30,
    7: 31,
    8: 32,
    9: 40,
    10: 44,
    11: 48,
    12: 49,
    13: 50,
    14: 51,
    15: 70,
    16: 71,
    17: 72,
    18: 80,
    19: 81
}

# SemanticKITTI SSC splits (sequence numbers).
KITTI_SPLITS: Dict[str, Tuple[str, ...]] = {
    'train': ('00', '01', '02', '03', '04', '05', '06', '07', '09', '10'),
    'val': ('08', ),
    'test': tuple(f'{seq:02d}' for seq in range(11, 22)),
}

# Occ3D-nuScenes labels as stored in ``labels.npz`` (the nuScenes-lidarseg order): 0 others,
# 1..16 the nuScenes-Occupancy classes with the same ids, 17 free.
OCC3D_CLASSES: Tuple[str, ...] = ('others', ) + NUSCENES_OCC_CLASSES[1:] + ('free', )
OCC3D_OTHERS = 0
OCC3D_FREE = 17
# The package's names for its Occ3D train ids: 0 empty (Occ3D free), 1..16 as in Occ3D and
# nuScenes-Occupancy, 17 others.
OCC3D_TRAIN_CLASSES: Tuple[str, ...] = NUSCENES_OCC_CLASSES + ('others', )


def occ3d_to_train_ids(labels):
    """Occ3D ids -> this package's convention (0 = empty) by swapping 0 and 17.

    Free (17) becomes 0, "others" (0) becomes 17, classes 1..16 keep their ids, so they are
    the nuScenes-Occupancy train ids. The swap is its own inverse (see
    :func:`train_ids_to_occ3d`). Works on numpy arrays and torch tensors; the result has the
    input's type and dtype. Values outside 0..17 pass through unchanged (the reader checks
    the range).
    """
    is_free = labels == OCC3D_FREE
    out = labels.copy() if hasattr(labels, 'copy') else labels.clone()
    out[labels == OCC3D_OTHERS] = OCC3D_FREE
    out[is_free] = OCC3D_OTHERS
    return out


def train_ids_to_occ3d(labels):
    """The inverse of :func:`occ3d_to_train_ids` (the same swap): 0 -> 17 free, 17 -> 0."""
    return occ3d_to_train_ids(labels)
