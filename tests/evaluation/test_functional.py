"""The pure metric functions against hand-computed confusion matrices."""
import numpy as np
import pytest

from projects.spot_occ.evaluation.functional import (confusion_matrix, lm_iou, lm_iou_stats,
                                                     occ3d_scores, ssc_scores)

# 4 classes: 0 empty, 1, 2, and 3 absent from both GT and prediction; one ignored voxel.
GT = np.array([0, 0, 1, 1, 1, 2, 2, 255, 0, 2, 0], dtype=np.uint8)
PRED = np.array([0, 1, 1, 1, 2, 2, 0, 1, 0, 2, 2], dtype=np.uint8)
EXPECTED_CONFUSION = np.array([[2, 1, 1, 0], [0, 2, 1, 0], [1, 0, 2, 0], [0, 0, 0, 0]])


def test_confusion_matrix_by_hand():
    confusion = confusion_matrix(PRED, GT, num_classes=4)
    assert confusion.dtype == np.int64
    np.testing.assert_array_equal(confusion, EXPECTED_CONFUSION)


def test_confusion_matrix_accumulates_and_keeps_grid_shape():
    pred, gt = PRED.reshape(11, 1, 1), GT.reshape(11, 1, 1)
    halves = confusion_matrix(pred[:5], gt[:5], 4) + confusion_matrix(pred[5:], gt[5:], 4)
    np.testing.assert_array_equal(halves, EXPECTED_CONFUSION)


@pytest.mark.parametrize('pred, gt, match', [
    (np.zeros(3), np.zeros(4), 'shape'),
    (np.array([0, 4]), np.array([0, 1]), 'prediction holds class ids'),
    (np.array([0, 255]), np.array([0, 1]), 'prediction holds class ids'),
    (np.array([0, 1]), np.array([0, 7]), 'GT holds class ids'),
])
def test_confusion_matrix_rejects_bad_input(pred, gt, match):
    with pytest.raises(ValueError, match=match):
        confusion_matrix(pred, gt, num_classes=4)


def test_prediction_on_ignored_voxels_is_not_checked_or_counted():
    confusion = confusion_matrix(np.array([1, 9]), np.array([1, 255]), num_classes=2)
    np.testing.assert_array_equal(confusion, [[0, 0], [0, 1]])


def test_confusion_matrix_mask_leaves_voxels_out():
    mask = np.ones(GT.shape, bool)
    mask[[0, 4]] = False  # one (0, 0) and one (1, 2) voxel
    expected = EXPECTED_CONFUSION.copy()
    expected[0, 0] -= 1
    expected[1, 2] -= 1
    np.testing.assert_array_equal(confusion_matrix(PRED, GT, 4, mask=mask), expected)
    grid_mask = mask.reshape(11, 1, 1)
    np.testing.assert_array_equal(
        confusion_matrix(PRED.reshape(11, 1, 1), GT.reshape(11, 1, 1), 4, mask=grid_mask), expected)
    np.testing.assert_array_equal(
        confusion_matrix(PRED, GT, 4, mask=np.ones(GT.shape, bool)), EXPECTED_CONFUSION)


@pytest.mark.parametrize('mask', [np.ones(11, np.uint8), np.ones(10, bool)])
def test_confusion_matrix_rejects_a_bad_mask(mask):
    with pytest.raises(ValueError, match='mask must be bool of the GT shape'):
        confusion_matrix(PRED, GT, 4, mask=mask)


# Occ3D-style ids with 5 labels: 0 others, 1, 2, 3 absent everywhere, 4 = free (the last).
OCC_GT = np.array([0, 0, 1, 1, 1, 4, 4, 4, 2, 255, 1], dtype=np.uint8)
OCC_PRED = np.array([0, 1, 1, 1, 4, 4, 0, 2, 1, 2, 0], dtype=np.uint8)
OCC_MASK = np.array([1, 1, 1, 1, 1, 1, 1, 1, 0, 1, 0], dtype=bool)


def test_occ3d_scores_by_hand():
    # in the mask, 255 left out: (0,0) (0,1) (1,1) (1,1) (1,4) (4,4) (4,0) (4,2)
    scores = occ3d_scores(confusion_matrix(OCC_PRED, OCC_GT, 5, mask=OCC_MASK))
    # others 1 / (2 + 2 - 1); label 1 2 / (3 + 3 - 2); label 2 predicted only: 0;
    # label 3 absent: NaN, left out; free 1 / (3 + 2 - 1), not in the mean
    np.testing.assert_allclose(scores['per_class_iou'], [1 / 3, 1 / 2, 0.0, np.nan, 1 / 4])
    assert scores['miou'] == pytest.approx((1 / 3 + 1 / 2 + 0.0) / 3)
    # without the mask (2,1) and (1,0) come in as well
    unmasked = occ3d_scores(confusion_matrix(OCC_PRED, OCC_GT, 5))
    np.testing.assert_allclose(unmasked['per_class_iou'], [1 / 4, 2 / 6, 0.0, np.nan, 1 / 4])
    assert unmasked['miou'] == pytest.approx((1 / 4 + 1 / 3 + 0.0) / 3)


def _challenge_miou(preds, gts, masks_camera, num_classes=18):
    """``Metric_mIoU`` of the Occ3D challenge (use_image_mask=True), written out literally."""
    hist = np.zeros((num_classes, num_classes))
    for pred, gt, mask in zip(preds, gts, masks_camera):
        masked_gt, masked_pred = gt[mask].flatten(), pred[mask].flatten()
        k = (masked_gt >= 0) & (masked_gt < num_classes)
        hist += np.bincount(
            num_classes * masked_gt[k].astype(int) + masked_pred[k].astype(int),
            minlength=num_classes**2).reshape(num_classes, num_classes)
    with np.errstate(divide='ignore', invalid='ignore'):
        per_class = np.diag(hist) / (hist.sum(1) + hist.sum(0) - np.diag(hist))
    return np.nanmean(per_class[:num_classes - 1]), per_class


def test_occ3d_scores_equal_the_challenge_formula():
    rng = np.random.default_rng(0)
    samples = []
    for _ in range(3):
        gt = rng.choice([0, 1, 2, 4, 11, 15, 16, 17, 17, 17, 17], size=(20, 20, 4))
        gt[rng.random(gt.shape) < 0.05] = 255
        pred = np.where(rng.random(gt.shape) < 0.6, gt, rng.integers(0, 17, gt.shape)) % 255
        pred[pred == 9] = 8  # label 9 never predicted, never in the GT: NaN
        samples.append((pred, gt, rng.random(gt.shape) < 0.7))
    expected_miou, expected_per_class = _challenge_miou(*zip(*samples))
    confusion = sum(confusion_matrix(p, g, 18, mask=m) for p, g, m in samples)
    scores = occ3d_scores(confusion)
    assert np.isnan(scores['per_class_iou'][9])
    assert scores['miou'] == pytest.approx(expected_miou, rel=1e-12)
    np.testing.assert_allclose(scores['per_class_iou'], expected_per_class, rtol=1e-12)


def test_occ3d_scores_rejects_a_non_square_matrix():
    with pytest.raises(ValueError, match=r'\(C, C\) with C >= 2'):
        occ3d_scores(np.zeros((18, 17)))


def test_ssc_scores_by_hand_semantickitti_convention():
    scores = ssc_scores(EXPECTED_CONFUSION, absent_class='zero')
    # geometry: TP = 2+1+2 = 5, FP (GT empty, predicted 1 or 2) = 2, FN (GT 1/2, pred 0) = 1
    assert scores['iou'] == pytest.approx(5 / 8)
    assert scores['precision'] == pytest.approx(5 / 7)
    assert scores['recall'] == pytest.approx(5 / 6)
    np.testing.assert_allclose(scores['per_class_iou'], [2 / 5, 2 / 4, 2 / 5, 0.0])
    # the empty class (IoU 0.4) is left out; the absent class 3 counts as 0
    assert scores['miou'] == pytest.approx((0.5 + 0.4 + 0.0) / 3)


def test_ssc_scores_openoccupancy_convention_propagates_nan():
    scores = ssc_scores(EXPECTED_CONFUSION, absent_class='nan')
    assert np.isnan(scores['per_class_iou'][3])
    assert np.isnan(scores['miou'])
    assert scores['iou'] == pytest.approx(5 / 8)


def test_ssc_scores_skip_convention_is_nanmean():
    scores = ssc_scores(EXPECTED_CONFUSION, absent_class='skip')
    assert scores['miou'] == pytest.approx((0.5 + 0.4) / 2)


def test_all_conventions_agree_when_every_class_is_present():
    confusion = EXPECTED_CONFUSION[:3, :3]
    results = [ssc_scores(confusion, mode) for mode in ('zero', 'nan', 'skip')]
    for other in results[1:]:
        assert other['miou'] == pytest.approx(results[0]['miou'])
        np.testing.assert_allclose(other['per_class_iou'], results[0]['per_class_iou'])


def _semantickitti_reference(pred, gt, num_classes):
    """The formulas of SemanticKITTI's evaluate_completion.py, written out slowly.

    Its matrix is indexed [prediction, GT]; IoU adds 1e-15 to the union, precision and recall
    add float32 eps to the denominators.
    """
    keep = gt != 255
    conf = np.zeros((num_classes, num_classes), dtype=np.int64)
    for p, g in zip(pred[keep], gt[keep]):
        conf[p, g] += 1
    tp = np.diag(conf)
    iou = tp / (tp + (conf.sum(1) - tp) + (conf.sum(0) - tp) + 1e-15)
    eps = np.finfo(np.float32).eps
    return dict(
        iou=conf[1:, 1:].sum() / (conf.sum() - conf[0, 0]),
        precision=conf[1:, 1:].sum() / (conf[1:, :].sum() + eps),
        recall=conf[1:, 1:].sum() / (conf[:, 1:].sum() + eps),
        miou=iou[1:].mean(),
        per_class_iou=iou)


def test_ssc_scores_match_slow_semantickitti_reference():
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 5, size=4000)  # classes 0..4 of 6: class 5 absent everywhere
    gt[rng.random(4000) < 0.1] = 255
    pred = np.where(rng.random(4000) < 0.6, gt, rng.integers(0, 5, size=4000)) % 5
    expected = _semantickitti_reference(pred, gt, 6)
    scores = ssc_scores(confusion_matrix(pred, gt, 6), absent_class='zero')
    for key in ('iou', 'precision', 'recall', 'miou'):
        assert scores[key] == pytest.approx(expected[key], rel=1e-9)
    np.testing.assert_allclose(scores['per_class_iou'], expected['per_class_iou'], rtol=1e-9)


def test_ssc_scores_rejects_unknown_convention():
    with pytest.raises(ValueError, match='absent_class'):
        ssc_scores(EXPECTED_CONFUSION, absent_class='mean')


def _layer_masks():
    masks = np.zeros((3, 3, 4), dtype=bool)  # (L, Q, V); query 2 is empty at every layer
    masks[0, 0, [0, 1]] = True
    masks[0, 1, 0] = True
    masks[1, 0, [0, 1]] = True
    masks[1, 1, 1] = True
    masks[2, 0, 0] = True
    return masks


def test_lm_iou_by_hand():
    # layers 0->1: query 0 IoU 1, query 1 IoU 0/2 -> 0.5
    # layers 1->2: query 0 IoU 1/2, query 1 IoU 0/1 -> 0.25; query 2 (empty union) left out
    np.testing.assert_allclose(lm_iou(_layer_masks()), [0.5, 0.25])
    sums, counts = lm_iou_stats(_layer_masks())
    np.testing.assert_allclose(sums, [1.0, 0.5])
    np.testing.assert_array_equal(counts, [2, 2])


def test_lm_iou_rejects_bad_input():
    with pytest.raises(ValueError, match='bool'):
        lm_iou(_layer_masks().astype(np.float32))
    with pytest.raises(ValueError, match='at least 2 layers'):
        lm_iou(_layer_masks()[:1])
