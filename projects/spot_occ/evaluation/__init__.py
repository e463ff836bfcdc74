"""Occupancy evaluation: pure numpy scores (:mod:`.functional`) and the registered metric."""
from .functional import confusion_matrix, lm_iou, lm_iou_stats, ssc_scores
from .metrics import OccupancyMetric

__all__ = ['confusion_matrix', 'ssc_scores', 'lm_iou', 'lm_iou_stats', 'OccupancyMetric']
