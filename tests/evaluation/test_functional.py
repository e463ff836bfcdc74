"""The pure metric functions against hand-computed confusion matrices."""
import numpy as np
import pytest

from projects.spot_occ.evaluation.functional import (confusion_matrix, lm_iou, lm_iou_stats,
                                                     ssc_scores)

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
