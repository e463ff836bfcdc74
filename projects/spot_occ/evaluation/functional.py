"""Occupancy metrics as pure numpy functions (no torch, no mmengine).

Glossary: C classes (index 0 = empty), L decoder prediction sets (layers), Q queries,
V voxels.

Both official evaluators accumulate ONE confusion matrix over the whole split and derive every
score from it (never a mean of per-frame scores):

- SC (scene completion, geometry): a voxel is occupied when its class is > 0;
  IoU = TP / (TP + FP + FN), precision = TP / (TP + FP), recall = TP / (TP + FN).
- SSC (semantic scene completion): IoU_c = TP_c / (TP_c + FP_c + FN_c) and
  mIoU = mean of IoU_c over c = 1..C-1 (empty excluded).

Classes absent from both GT and prediction (zero union) are where the evaluators differ:

- ``'zero'`` = SemanticKITTI ``evaluate_completion.py`` (``np_ioueval.iouEval``): the union
  gets ``+ 1e-15``, so an absent class scores IoU 0 and still counts in the mean. Precision
  and recall with a zero denominator are 0 as well (their ``+ float32 eps``).
- ``'nan'`` = OpenOccupancy (nuScenes-Occupancy) ``cm_to_ious`` + ``format_SSC_results``:
  ``tp / union`` is 0/0 = NaN and the mean is a plain ``sum / len``, so one absent class
  makes the mIoU NaN. On the full validation split every class is present, so both agree.
- ``'skip'`` (not an official convention): NaN per class, mIoU = nanmean over the present
  classes. Meant for partial splits and smoke tests.

Where the denominator is non-zero all three give exactly ``tp / denominator`` (the official
``+ eps`` terms change the result by < 1e-12 relative at realistic voxel counts).

Occ3D-nuScenes (:func:`occ3d_scores`) follows a third evaluator, ``Metric_mIoU`` of the
CVPR 2023 occupancy challenge (OpenDriveLab/CVPR2023-3D-Occupancy-Prediction; Tian et al.,
"Occ3D", NeurIPS 2023 Datasets and Benchmarks): Occ3D's own label ids, 0 = "others" and the
LAST id (17) = free; IoU_c = TP_c / (GT_c + Pred_c - TP_c), NaN for a label absent from both
GT and prediction; mIoU = ``nanmean`` over every label but free ("others" included). The
voxels counted are those inside ``mask_camera`` (the ``mask`` of :func:`confusion_matrix`).
"""
from typing import Dict, Optional, Tuple

import numpy as np

ABSENT_CLASS_MODES = ('zero', 'nan', 'skip')


def confusion_matrix(pred: np.ndarray,
                     gt: np.ndarray,
                     num_classes: int,
                     ignore_index: int = 255,
                     mask: Optional[np.ndarray] = None) -> np.ndarray:
    """Voxel counts per (GT class, predicted class); accumulable by summation.

    Args:
        pred (np.ndarray): predicted classes, any integer dtype, values in ``[0, C)``.
        gt (np.ndarray): GT classes of the same shape, values in ``[0, C)`` or
            ``ignore_index``.
        num_classes (int): C, empty class included.
        ignore_index (int): GT value of voxels left out. Defaults to 255.
        mask (np.ndarray, optional): bool of the same shape; voxels where it is False are left
            out as well (Occ3D's ``mask_camera``). Defaults to None: every voxel counts.

    Returns:
        np.ndarray: (C, C) int64, rows = GT class, columns = predicted class.
    """
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.shape != gt.shape:
        raise ValueError(f'evaluation/functional.py: prediction shape {pred.shape} != GT '
                         f'shape {gt.shape}')
    keep = gt != ignore_index
    if mask is not None:
        keep &= _check_mask(mask, gt.shape)
    gt = gt[keep].astype(np.int64)
    pred = pred[keep].astype(np.int64)
    _check_range(gt, num_classes, 'GT')
    _check_range(pred, num_classes, 'prediction')
    counts = np.bincount(gt * num_classes + pred, minlength=num_classes * num_classes)
    return counts.reshape(num_classes, num_classes)  # (C, C)


def _check_mask(mask: np.ndarray, shape: Tuple[int, ...]) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.dtype != np.bool_ or mask.shape != shape:
        raise ValueError(f'evaluation/functional.py: mask must be bool of the GT shape {shape}, '
                         f'got {mask.dtype} {mask.shape} (Occ3D stores its masks as uint8: '
                         'convert with .astype(bool))')
    return mask


def _check_range(values: np.ndarray, num_classes: int, what: str) -> None:
    if values.size and (values.min() < 0 or values.max() >= num_classes):
        raise ValueError(f'evaluation/functional.py: {what} holds class ids outside '
                         f'[0, {num_classes}) (min {values.min()}, max {values.max()}) on '
                         'non-ignored voxels')


def _divide(numerator: np.ndarray, denominator: np.ndarray, absent_class: str) -> np.ndarray:
    """``numerator / denominator`` with zero denominators set to 0 or NaN."""
    numerator = np.asarray(numerator, dtype=np.float64)
    denominator = np.asarray(denominator, dtype=np.float64)
    fill = 0.0 if absent_class == 'zero' else np.nan
    out = np.full(np.broadcast(numerator, denominator).shape, fill)
    np.divide(numerator, denominator, out=out, where=denominator > 0)
    return out


def ssc_scores(confusion: np.ndarray, absent_class: str = 'zero') -> Dict[str, object]:
    """SC and SSC scores (fractions, not percent) from a split-level confusion matrix.

    Args:
        confusion (np.ndarray): (C, C) counts, rows GT, columns prediction, as returned by
            :func:`confusion_matrix` and summed over the split.
        absent_class (str): how a zero denominator scores, see the module docstring:
            ``'zero'`` (SemanticKITTI), ``'nan'`` (OpenOccupancy) or ``'skip'``.
            Defaults to ``'zero'``.

    Returns:
        dict: ``iou``, ``precision``, ``recall`` (float, SC), ``miou`` (float, SSC over classes
        1..C-1) and ``per_class_iou`` ((C,) float64, index 0 = empty).
    """
    if absent_class not in ABSENT_CLASS_MODES:
        raise ValueError(f'evaluation/functional.py: absent_class must be one of '
                         f'{ABSENT_CLASS_MODES}, got {absent_class!r}')
    confusion = np.asarray(confusion, dtype=np.int64)
    if confusion.ndim != 2 or confusion.shape[0] != confusion.shape[1]:
        raise ValueError(f'evaluation/functional.py: confusion must be (C, C), got '
                         f'{confusion.shape}')
    geo_tp, geo_fp, geo_fn = _occupancy_counts(confusion)
    tp = np.diag(confusion)
    fp = confusion.sum(axis=0) - tp
    fn = confusion.sum(axis=1) - tp
    per_class_iou = _divide(tp, tp + fp + fn, absent_class)  # (C,)
    semantic = per_class_iou[1:]
    if absent_class == 'skip':
        semantic = semantic[~np.isnan(semantic)]
    return dict(
        iou=float(_divide(geo_tp, geo_tp + geo_fp + geo_fn, absent_class)),
        precision=float(_divide(geo_tp, geo_tp + geo_fp, absent_class)),
        recall=float(_divide(geo_tp, geo_tp + geo_fn, absent_class)),
        miou=float(semantic.mean()) if semantic.size else float('nan'),
        per_class_iou=per_class_iou)


def occ3d_scores(confusion: np.ndarray) -> Dict[str, object]:
    """Occ3D-nuScenes mIoU (fraction) from a split-level confusion matrix in Occ3D's ids.

    The challenge's formula: ``IoU_c = diag / (row sum + column sum - diag)`` per label,
    0/0 = NaN (a label absent from both GT and prediction), ``miou = nanmean`` over labels
    0..C-2, i.e. every label but the last, free (module docstring).

    Args:
        confusion (np.ndarray): (C, C) counts indexed by Occ3D ids (C = 18: 0 others .. 16
            vegetation, 17 free), rows GT, columns prediction, summed over the split; the
            voxels are usually those inside ``mask_camera``.

    Returns:
        dict: ``miou`` (float; NaN when every non-free label is absent) and ``per_class_iou``
        ((C,) float64, free included, NaN where absent).
    """
    confusion = np.asarray(confusion, dtype=np.int64)
    if confusion.ndim != 2 or confusion.shape[0] != confusion.shape[1] or confusion.shape[0] < 2:
        raise ValueError(f'evaluation/functional.py: confusion must be (C, C) with C >= 2 (the '
                         f'last label free), got {confusion.shape}')
    tp = np.diag(confusion)
    union = confusion.sum(axis=0) + confusion.sum(axis=1) - tp
    per_class_iou = _divide(tp, union, 'nan')  # (C,)
    labels = per_class_iou[:-1]  # free excluded
    present = labels[~np.isnan(labels)]
    return dict(
        miou=float(present.mean()) if present.size else float('nan'), per_class_iou=per_class_iou)


def _occupancy_counts(confusion: np.ndarray) -> Tuple[int, int, int]:
    """Binary (occupied = class > 0) TP, FP, FN from the (C, C) matrix."""
    tp = int(confusion[1:, 1:].sum())
    fp = int(confusion[0, 1:].sum())
    fn = int(confusion[1:, 0].sum())
    return tp, fp, fn


def lm_iou_stats(layer_masks: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Per layer pair, the summed IoU of a query's masks at layers l-1 and l, and the count.

    This is the package's one LM-IoU (paper sec. 3.4, eq. 7), used by ``OccupancyMetric``,
    the tests and the tools. Eq. 7 averages over all N_q queries but leaves 0/0 undefined:
    queries whose masks are empty at both layers (zero union) are left out of the mean here.
    Counting them as IoU 1 would score a query that predicts nothing as perfectly stable, so
    a decoder with many idle "no object" queries would look consistent for that reason
    alone. Summing these statistics over samples and dividing gives LM-IoU over a split (the
    mean over every sample's non-idle queries).

    Args:
        layer_masks (np.ndarray): (L, Q, V) bool, the binary mask of each query at each
            prediction set.

    Returns:
        tuple[np.ndarray, np.ndarray]: (L-1,) float64 IoU sums and (L-1,) int64 query
        counts; entry l-1 compares layers l-1 and l.
    """
    masks = np.asarray(layer_masks)
    if masks.ndim != 3 or masks.dtype != np.bool_:
        raise ValueError(f'evaluation/functional.py: layer_masks must be (L, Q, V) bool, got '
                         f'{masks.shape} {masks.dtype}')
    if masks.shape[0] < 2:
        raise ValueError('evaluation/functional.py: LM-IoU needs masks of at least 2 layers, '
                         f'got {masks.shape[0]}')
    previous, current = masks[:-1], masks[1:]  # (L-1, Q, V) each
    intersection = np.logical_and(previous, current).sum(axis=-1)  # (L-1, Q)
    union = np.logical_or(previous, current).sum(axis=-1)  # (L-1, Q)
    valid = union > 0
    iou = _divide(intersection, union, 'zero')  # (L-1, Q), 0 where not valid
    return iou.sum(axis=-1), valid.sum(axis=-1).astype(np.int64)


def lm_iou(layer_masks: np.ndarray) -> np.ndarray:
    """Layer-wise mean IoU (paper eq. 7) of one sample.

    ``LM-IoU^(l) = 1/Q * sum_q |M_q^(l-1) & M_q^(l)| / |M_q^(l-1) | M_q^(l)|`` for l = 1..L-1,
    with queries of zero union left out of the mean (see :func:`lm_iou_stats`).

    Args:
        layer_masks (np.ndarray): (L, Q, V) bool.

    Returns:
        np.ndarray: (L-1,) float64 fractions; NaN where no query had a non-empty mask.
    """
    sums, counts = lm_iou_stats(layer_masks)
    return _divide(sums, counts, 'nan')
