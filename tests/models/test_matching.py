"""Hungarian matching of the set criterion: per-sample independence and sanity."""
import torch
from mmdet3d.registry import MODELS

import projects.spot_occ  # noqa: F401
from projects.spot_occ.models.layers.position_encoding import grid_coords

SHAPE, FACTOR, NUM_CLASSES, Q = (4, 4, 2), 2, 4, 6


def _criterion():
    return MODELS.build(
        dict(
            type='MaskSetCriterion',
            num_classes=NUM_CLASSES,
            upsample_factor=FACTOR,
            num_points=32,
            num_matching_points=64))


def _sample(seed):
    gen = torch.Generator().manual_seed(seed)
    gt = torch.randint(
        0, NUM_CLASSES, [s * FACTOR for s in SHAPE], generator=gen, dtype=torch.uint8)
    coords = grid_coords(SHAPE)[torch.randperm(32, generator=gen)[:20]]
    return gt, coords, torch.randn(
        Q, NUM_CLASSES + 1, generator=gen), torch.randn(
            Q, 20, generator=gen)


def test_batch_of_two_equals_two_single_calls():
    criterion = _criterion()
    samples = [_sample(0), _sample(1)]
    torch.manual_seed(0)
    targets = [criterion.build_targets(gt, coords, SHAPE) for gt, coords, _, _ in samples]
    cls_scores = torch.stack([s[2] for s in samples])
    masks = [s[3] for s in samples]
    batch = criterion(cls_scores, masks, targets)
    singles = [criterion(cls_scores[b:b + 1], masks[b:b + 1], targets[b:b + 1]) for b in range(2)]
    for b in range(2):
        pair = criterion.assign(cls_scores[b], masks[b], targets[b])
        query_index, gt_index = pair
        assert query_index.numel() == targets[b].labels.numel()
        assert sorted(gt_index.tolist()) == list(range(targets[b].labels.numel()))
    # class loss is a weighted mean over all queries of the batch: equal weights here
    torch.testing.assert_close(batch['loss_cls'],
                               (singles[0]['loss_cls'] + singles[1]['loss_cls']) / 2)


def test_matching_recovers_planted_queries():
    criterion = _criterion()
    gen = torch.Generator().manual_seed(2)
    coarse = torch.randint(0, NUM_CLASSES, SHAPE, generator=gen, dtype=torch.uint8)
    gt = coarse
    for axis in range(3):
        gt = gt.repeat_interleave(FACTOR, dim=axis)
    coords = grid_coords(SHAPE)
    targets = criterion.build_targets(gt, coords, SHAPE)
    labels = targets.labels
    # query 2i+1 predicts object i exactly (class and mask); the others predict "no object"
    cls_scores = torch.full((Q, NUM_CLASSES + 1), -10.0)
    cls_scores[:, -1] = 10.0
    masks = torch.full((Q, coords.shape[0]), -10.0)
    for obj, label in enumerate(labels[:Q // 2]):
        cls_scores[2 * obj + 1, label] = 20.0
        cls_scores[2 * obj + 1, -1] = -10.0
        masks[2 * obj + 1] = torch.where(coarse[tuple(coords.t())] == label, 10.0, -10.0)
    query_index, gt_index = criterion.assign(cls_scores, masks, targets)
    planted = dict(zip(query_index.tolist(), gt_index.tolist()))
    for obj in range(min(Q // 2, labels.numel())):
        assert planted[2 * obj + 1] == obj


def test_no_gt_gives_empty_match():
    criterion = _criterion()
    _, coords, cls_scores, masks = _sample(3)
    gt = torch.full([s * FACTOR for s in SHAPE], 255, dtype=torch.uint8)
    query_index, gt_index = criterion.assign(cls_scores, masks,
                                             criterion.build_targets(gt, coords, SHAPE))
    assert query_index.numel() == 0 and gt_index.numel() == 0
