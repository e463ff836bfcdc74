"""Per-class statistics of an occupancy split: its GT grids as a dataset config loads them, voxel
counts, the CE class weights and point-sampling weights they give (docs/design.md sec 4), and
the per-voxel majority grid (the trivial predictor of ``tools/trivial_baselines.py``).

Glossary: K classes (0 = empty), (X, Y, Z) the GT grid.
"""
from typing import Iterable, Iterator, Sequence, Tuple

import numpy as np

from .class_names import IGNORE_INDEX


def gt_dataset(dataset_cfg):
    """The dataset of ``dataset_cfg`` with its pipeline cut down to its GT step
    (``LoadOccupancyGT`` or ``LoadOcc3DOccupancy``, ``transforms.GT_LOADERS``)."""
    from mmdet3d.registry import DATASETS

    from .transforms import GT_LOADERS
    steps = [step for step in dataset_cfg['pipeline'] if step['type'] in GT_LOADERS]
    if not steps:
        raise ValueError(f'the dataset pipeline has none of the GT steps {GT_LOADERS}')
    return DATASETS.build(dict(dataset_cfg, pipeline=steps, test_mode=True))


def gt_grids(dataset_cfg) -> Iterator[np.ndarray]:
    """Yield the uint8 GT grids of a dataset config, loaded by its GT step."""
    dataset = gt_dataset(dataset_cfg)
    for index in range(len(dataset)):
        yield np.asarray(dataset[index]['gt_occ'], dtype=np.uint8)


def majority_grid(grids, num_classes: int, ignore_index: int = 255) -> np.ndarray:
    """(X, Y, Z) per-voxel most frequent valid class over ``grids`` (0 where never valid)."""
    counts = None
    for grid in grids:
        if counts is None:
            counts = np.zeros(grid.shape + (num_classes, ), np.int32)  # (X, Y, Z, C)
        valid = grid != ignore_index
        np.add.at(counts, (*np.nonzero(valid), grid[valid]), 1)
    if counts is None:
        raise ValueError('the training split is empty')
    return counts.argmax(axis=-1).astype(np.uint8)


def count_labels(grids: Iterable[np.ndarray], num_classes: int) -> Tuple[np.ndarray, int, int]:
    """Voxels per class over ``grids`` of uint8 labels (0..K-1, 255 ignored).

    Returns:
        tuple: (K,) int64 counts, the number of ignored voxels, the number of grids.
    """
    counts = np.zeros(256, np.int64)
    num_grids = 0
    for grid in grids:
        counts += np.bincount(np.asarray(grid, np.uint8).reshape(-1), minlength=256)
        num_grids += 1
    unknown = np.nonzero(counts[num_classes:IGNORE_INDEX])[0] + num_classes
    if unknown.size:
        raise ValueError(f'class_statistics.py: GT labels {unknown.tolist()} are >= the '
                         f'{num_classes} classes of the config')
    return counts[:num_classes], int(counts[IGNORE_INDEX]), num_grids


def ce_class_weights(counts: Sequence[int]) -> np.ndarray:
    """(K,) CE weights ``ln(n_0) / ln(n_c)`` (docs/design.md sec 4 with f = counts, no-object not
    included); NaN where undefined: n_c < 2, or every class when n_0 < 2."""
    counts = np.asarray(counts, np.float64)
    weights = np.full(counts.shape, np.nan)
    if counts[0] >= 2:
        defined = counts >= 2
        weights[defined] = np.log(counts[0]) / np.log(counts[defined])
    return weights


def sampling_weights(counts: Sequence[int]) -> np.ndarray:
    """(K,) ``MaskSetCriterion`` draw weights of the classes, NaN where n_c = 0.

    Absent classes have 1 / f = inf, never the minimum, so the present ones weigh as
    ``class_point_weights`` gives them once the absent ones are dropped.
    """
    from ..models.losses.point_sampling import class_point_weights
    counts = np.asarray(counts, np.float64)
    weights = np.full(counts.shape, np.nan)
    present = counts > 0
    if present.any():
        weights[present] = class_point_weights(counts[present]).numpy()[:present.sum()]
    return weights
