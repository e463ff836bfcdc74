"""Occupancy evaluation: pure numpy scores (:mod:`.functional`), RayIoU in torch
(:mod:`.ray_iou`) and the registered metric."""
from .functional import confusion_matrix, lm_iou, lm_iou_stats, occ3d_scores, ssc_scores
from .metrics import OccupancyMetric
from .ray_iou import ray_iou_scores, ray_iou_stats

__all__ = [
    'confusion_matrix', 'ssc_scores', 'occ3d_scores', 'lm_iou', 'lm_iou_stats', 'ray_iou_stats',
    'ray_iou_scores', 'OccupancyMetric'
]
