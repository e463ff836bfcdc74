"""The Occ3D-nuScenes benchmark behind ``OccupancyMetric(benchmark='occ3d')``: what one sample
is reduced to, and the split's scores and table.

Glossary: C = 18 Occ3D labels (0 others, 1..16 as nuScenes-Occupancy, 17 free), (X, Y, Z) =
(200, 200, 16) voxels of 0.4 m over [-40, -40, -1, 40, 40, 5.4] m (ego frame), K ray origins.

Numbers reported (percent), each over the whole split:

* ``mIoU_camera_mask``: THE Occ3D-nuScenes mIoU, the challenge's ``Metric_mIoU`` with
  ``use_image_mask=True`` (:func:`~projects.spot_occ.evaluation.functional.occ3d_scores`):
  only the voxels inside ``mask_camera`` count.
* ``mIoU_lidar_mask`` (``use_lidar_mask=True``) and ``mIoU_no_mask`` (every voxel with a GT
  label): the same formula over other voxel sets. A model trained with the camera mask and
  one trained without it differ by many points on the first; always say which number is
  meant.
* ``RayIoU``, ``RayIoU@1``, ``RayIoU@2``, ``RayIoU@4`` (SparseOcc,
  :mod:`projects.spot_occ.evaluation.ray_iou`): no mask.
* per class: ``IoU_<mask>_<class>`` and ``RayIoU_<class>`` (mean over the thresholds).

Predictions and GT arrive in this package's train ids (0 empty, 1..16, 17 others,
:data:`~projects.spot_occ.datasets.class_names.OCC3D_TRAIN_CLASSES`; GT 255 = ignored) and are
scored in Occ3D's ids (:func:`~projects.spot_occ.datasets.class_names.train_ids_to_occ3d`).
"""
from typing import Dict, List, Optional, Sequence, Union

import numpy as np
import torch
from terminaltables import AsciiTable

from ..datasets.class_names import IGNORE_INDEX, OCC3D_CLASSES, OCC3D_FREE, train_ids_to_occ3d
from .functional import confusion_matrix, occ3d_scores
from .ray_iou import RAY_IOU_THRESHOLDS, ray_iou_scores, ray_iou_stats

OCC3D_POINT_CLOUD_RANGE = (-40.0, -40.0, -1.0, 40.0, 40.0, 5.4)  # metres, ego frame
OCC3D_VOXEL_SIZE = 0.4  # metres
VOXEL_MASKS = ('camera_mask', 'lidar_mask', 'no_mask')
MASK_TITLES = dict(camera_mask='camera mask', lidar_mask='LiDAR mask', no_mask='no mask')
SCORED_CLASSES = OCC3D_CLASSES[:OCC3D_FREE]  # 'others' .. 'vegetation'; free is not scored

Grid = Union[torch.Tensor, np.ndarray]


def _numpy(grid: Grid) -> np.ndarray:
    return grid.detach().cpu().numpy() if isinstance(grid, torch.Tensor) else np.asarray(grid)


def voxel_sizes(point_cloud_range: Sequence[float], shape: Sequence[int]) -> List[float]:
    """Voxel edge per axis (metres) of a grid of ``shape`` over ``point_cloud_range``."""
    if len(point_cloud_range) != 6 or len(shape) != 3:
        raise ValueError(f'evaluation/occ3d_benchmark.py: point_cloud_range must have 6 values '
                         f'and the grid 3 axes, got {list(point_cloud_range)} and {tuple(shape)}')
    return [(point_cloud_range[axis + 3] - point_cloud_range[axis]) / shape[axis]
            for axis in range(3)]


def occ3d_sample_stats(pred: Grid,
                       gt: Grid,
                       mask_camera: Grid,
                       mask_lidar: Grid,
                       ray_origins: Optional[np.ndarray] = None,
                       ignore_index: int = IGNORE_INDEX,
                       point_cloud_range: Sequence[float] = OCC3D_POINT_CLOUD_RANGE
                       ) -> Dict[str, object]:
    """One sample's accumulable statistics, in Occ3D's ids.

    Args:
        pred (torch.Tensor | np.ndarray): (X, Y, Z) predicted train ids. RayIoU runs on its
            device.
        gt (torch.Tensor | np.ndarray): (X, Y, Z) GT train ids, ``ignore_index`` allowed.
        mask_camera (torch.Tensor | np.ndarray): (X, Y, Z) bool, Occ3D's ``mask_camera``.
        mask_lidar (torch.Tensor | np.ndarray): (X, Y, Z) bool, Occ3D's ``mask_lidar``.
        ray_origins (np.ndarray, optional): (K, 3) LiDAR origins in metres, ego frame.
            Defaults to None: no RayIoU statistics.
        ignore_index (int): GT label left out. Defaults to 255.
        point_cloud_range (Sequence[float]): the grid's ``[x_min, y_min, z_min, x_max, y_max,
            z_max]`` in metres; the voxel size per axis is its extent over the grid shape.
            Defaults to Occ3D's (0.4 m voxels at (200, 200, 16)).

    Returns:
        dict: ``confusion_<mask>`` ((C, C) int64) for each of :data:`VOXEL_MASKS` and, with
        origins, ``ray`` (the counts of :func:`~projects.spot_occ.evaluation.ray_iou.
        ray_iou_stats`).
    """
    pred_occ3d = train_ids_to_occ3d(_numpy(pred))
    gt_occ3d = train_ids_to_occ3d(_numpy(gt))
    masks = dict(camera_mask=_numpy(mask_camera), lidar_mask=_numpy(mask_lidar), no_mask=None)
    stats = {
        f'confusion_{name}':
        confusion_matrix(pred_occ3d, gt_occ3d, len(OCC3D_CLASSES), ignore_index, mask)  # (C, C)
        for name, mask in masks.items()
    }
    if ray_origins is not None:
        device = pred.device if isinstance(pred, torch.Tensor) else torch.device('cpu')
        stats['ray'] = ray_iou_stats(
            torch.from_numpy(pred_occ3d).to(device),
            torch.from_numpy(gt_occ3d).to(device),
            torch.as_tensor(np.asarray(ray_origins, dtype=np.float64)).reshape(-1, 3),
            num_classes=len(OCC3D_CLASSES),
            free_label=OCC3D_FREE,
            voxel_size=voxel_sizes(point_cloud_range, pred_occ3d.shape),
            pc_range=tuple(point_cloud_range),
            ignore_label=ignore_index)
    return stats


def occ3d_metrics(results: List[dict], with_ray_iou: bool) -> Dict[str, float]:
    """Scores in percent over the split from the samples' :func:`occ3d_sample_stats`.

    Returns:
        dict: the keys of the module docstring, the mIoUs and RayIoUs first.
    """
    metrics, per_class = {}, {}
    for mask in VOXEL_MASKS:
        scores = occ3d_scores(np.sum([r[f'confusion_{mask}'] for r in results], axis=0))
        metrics[f'mIoU_{mask}'] = scores['miou'] * 100
        for name, iou in zip(SCORED_CLASSES, scores['per_class_iou']):
            per_class[f'IoU_{mask}_{name}'] = float(iou) * 100
    if with_ray_iou:
        stats = {key: np.sum([r['ray'][key] for r in results], axis=0) for key in results[0]['ray']}
        scores = ray_iou_scores(stats, free_label=OCC3D_FREE)
        metrics['RayIoU'] = scores['ray_iou'] * 100
        for t in RAY_IOU_THRESHOLDS:
            metrics[f'RayIoU@{t:g}'] = scores[f'ray_iou@{t:g}'] * 100
        class_means = scores["per_class"][:, :OCC3D_FREE].mean(
            axis=0)  # (C - 1,), NaN at all t or none
        for name, iou in zip(SCORED_CLASSES, class_means):
            per_class[f'RayIoU_{name}'] = float(iou) * 100
    metrics.update(per_class)
    return metrics


def occ3d_table(metrics: Dict[str, float], with_ray_iou: bool) -> str:
    """The per-class table, every column naming the mask it used, and the headline numbers."""
    columns = [(f'IoU_{mask}_', f'mIoU_{mask}', f'IoU, {MASK_TITLES[mask]}')
               for mask in VOXEL_MASKS]
    if with_ray_iou:
        columns.append(('RayIoU_', 'RayIoU', 'RayIoU, no mask'))
    rows = [['class'] + [title for _, _, title in columns]]
    rows += [[name] + [f'{metrics[prefix + name]:.2f}' for prefix, _, _ in columns]
             for name in SCORED_CLASSES]
    rows.append(['mean'] + [f'{metrics[mean]:.2f}' for _, mean, _ in columns])
    table = AsciiTable(rows, title='Occ3D-nuScenes (percent)')
    table.inner_footing_row_border = True
    lines = [
        table.table,
        f'mIoU, camera mask (the official Occ3D-nuScenes mIoU): {metrics["mIoU_camera_mask"]:.2f}',
        f'mIoU, LiDAR mask: {metrics["mIoU_lidar_mask"]:.2f}',
        f'mIoU, no mask (every voxel with a GT label): {metrics["mIoU_no_mask"]:.2f}'
    ]
    if with_ray_iou:
        at = ', '.join(f'@{t:g} m {metrics[f"RayIoU@{t:g}"]:.2f}' for t in RAY_IOU_THRESHOLDS)
        lines.append(f'RayIoU, no mask: {metrics["RayIoU"]:.2f} (mean of {at})')
    else:
        lines.append('RayIoU: not computed (with_ray_iou=False)')
    return '\n'.join(lines)
