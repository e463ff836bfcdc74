"""RayIoU: the vectorised voxel walk against a slow per-ray reference, hand-made grids, scores."""
import math

import numpy as np
import pytest
import torch

from projects.spot_occ.evaluation.ray_iou import (first_hits, generate_rays, ray_iou_scores,
                                                  ray_iou_stats, sparseocc_pitches)
from tests.conftest import DEVICES

FREE = 17
UNIT = dict(voxel_size=1.0, pc_range=[0, 0, 0, 10, 6, 4], free_label=FREE)  # (10, 6, 4) grid


def _empty(shape=(10, 6, 4)):
    return torch.full(shape, FREE, dtype=torch.uint8)


def _reference_hit(grid, origin, direction, voxel_size, pc_range, free_label):
    """One ray, the textbook Amanatides-Woo walk with the branches of SparseOcc's kernel.

    Accumulates ``t_max += t_delta`` (the kernel's way, not the fast code's recomputation) and
    steps z before y before x on ties. Returns (label, depth of the exit from the hit voxel),
    (free_label, nan) for a miss.
    """
    lower, size = np.asarray(pc_range[:3], float), np.broadcast_to(voxel_size, 3).astype(float)
    voxel = [int(math.floor((origin[a] - lower[a]) / size[a])) for a in range(3)]
    step = [1 if direction[a] >= 0 else -1 for a in range(3)]
    t_max, t_delta = [math.inf] * 3, [math.inf] * 3
    for a in range(3):
        if direction[a] != 0:
            face = lower[a] + (voxel[a] + (step[a] > 0)) * size[a]
            t_max[a] = (face - origin[a]) / direction[a]
            t_delta[a] = size[a] / abs(direction[a])
    was_inside = False
    while True:
        inside = all(0 <= voxel[a] < grid.shape[a] for a in range(3))
        if not inside and (was_inside or _moving_away(voxel, step, direction, grid.shape)):
            return free_label, math.nan
        if inside and grid[tuple(voxel)] != free_label:
            return int(grid[tuple(voxel)]), min(t_max)
        was_inside |= inside
        if t_max[0] < t_max[1]:
            axis = 0 if t_max[0] < t_max[2] else 2
        else:
            axis = 1 if t_max[1] < t_max[2] else 2
        voxel[axis] += step[axis]
        t_max[axis] += t_delta[axis]


def _moving_away(voxel, step, direction, shape):
    return any((voxel[a] < 0 and (step[a] < 0 or direction[a] == 0)) or (
        voxel[a] >= shape[a] and (step[a] > 0 or direction[a] == 0)) for a in range(3))


def _reference_hits(grid, origins, directions, voxel_size, pc_range, free_label):
    """(K, R) labels and depths, ray by ray."""
    grid = np.asarray(grid)
    labels = np.zeros((len(origins), len(directions)), np.int64)
    depth = np.zeros(labels.shape)
    for k, origin in enumerate(np.asarray(origins, float)):
        for r, direction in enumerate(np.asarray(directions, float)):
            labels[k, r], depth[k, r] = _reference_hit(grid, origin, direction, voxel_size,
                                                       pc_range, free_label)
    return labels, depth


def test_sparseocc_pitch_sequence_and_ray_count():
    pitches = sparseocc_pitches()
    assert len(pitches) == 39
    np.testing.assert_allclose(pitches[:10], [-math.atan(1 / k) for k in range(1, 11)])
    np.testing.assert_allclose(np.diff(pitches[9:]), math.atan(10) - math.atan(9), rtol=1e-9)
    assert pitches[-2] < 0.21 <= pitches[-1] < 0.22
    rays = generate_rays()
    assert rays.shape == (14040, 3) and rays.dtype == torch.float64
    torch.testing.assert_close(rays.norm(dim=1), torch.ones(14040, dtype=torch.float64))
    # pitch-major: ray 1 is the lowest pitch at azimuth 1 degree, ray 360 the second pitch
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    torch.testing.assert_close(rays[0], torch.tensor([c, 0.0, -s], dtype=torch.float64))
    assert math.degrees(math.atan2(rays[1, 1], rays[1, 0])) == pytest.approx(1.0)
    assert math.asin(rays[360, 2]) == pytest.approx(pitches[1])
    longer = generate_rays(num_pitches=44)
    assert longer.shape == (15840, 3)
    torch.testing.assert_close(longer[:14040], rays)


@pytest.mark.parametrize('device', DEVICES)
def test_wall_depth_is_the_exit_of_the_hit_voxel(device):
    occ = _empty()
    occ[6, 2, 1] = 4  # a car voxel spanning x in [6, 7)
    occ[2, 2, 1] = 9
    origins = torch.tensor([[0.5, 2.5, 1.5], [8.3, 2.5, 1.5]])
    directions = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    labels, depth = first_hits(occ.to(device), origins, directions, **UNIT)
    assert labels.device.type == device and labels.shape == (2, 2)
    # +x from x = 0.5 hits voxel 2 first and leaves it at x = 3; -x from x = 8.3 hits voxel 6
    # and leaves it at x = 6; -x from 0.5 and +x from 8.3 leave the grid
    assert labels.tolist() == [[9, FREE], [FREE, 4]]
    torch.testing.assert_close(depth[0, 0].cpu(), torch.tensor(2.5, dtype=torch.float64))
    torch.testing.assert_close(depth[1, 1].cpu(), torch.tensor(2.3, dtype=torch.float64))
    assert depth[0, 1].isnan() and depth[1, 0].isnan()


def test_occ3d_geometry_wall_in_metres():
    occ = _empty((200, 200, 16))
    occ[150, 100, 7] = 15  # x in [20, 20.4) m, y in [0, 0.4), z in [1.8, 2.2)
    labels, depth = first_hits(
        occ,
        torch.tensor([[0.9858, 0.1, 1.84]], dtype=torch.float64),
        torch.tensor([[1.0, 0.0, 0.0]]),
        voxel_size=0.4,
        pc_range=[-40, -40, -1, 40, 40, 5.4],
        free_label=FREE)
    assert labels.item() == 15
    assert depth.item() == pytest.approx(20.4 - 0.9858, abs=1e-9)


def test_first_class_along_the_ray_wins_and_the_origin_voxel_counts():
    occ = _empty()
    occ[3, 2, 1], occ[4, 2, 1] = 1, 2  # barrier then bicycle
    direction = torch.tensor([[1.0, 0.0, 0.0]])
    labels, depth = first_hits(occ, torch.tensor([[0.5, 2.5, 1.5]]), direction, **UNIT)
    assert labels.item() == 1 and depth.item() == pytest.approx(3.5)
    labels, depth = first_hits(occ, torch.tensor([[4.25, 2.5, 1.5]]), direction, **UNIT)
    assert labels.item() == 2 and depth.item() == pytest.approx(0.75)  # starts inside it


def test_ties_step_z_then_y_then_x():
    origin = torch.tensor([[0.5, 0.5, 0.5]])
    diagonal = torch.tensor([[1.0, 1.0, 0.0]]) / math.sqrt(2)  # through the corner (1, 1)
    occ = _empty()
    occ[1, 0, 0] = 4  # skipped: at the corner the walk moves in y first
    occ[1, 1, 0] = 5
    labels, depth = first_hits(occ, origin, diagonal, **UNIT)
    assert labels.item() == 5 and depth.item() == pytest.approx(1.5 * math.sqrt(2))
    occ[0, 1, 0] = 6  # visited for zero length: entered and left at the corner
    labels, depth = first_hits(occ, origin, diagonal, **UNIT)
    assert labels.item() == 6 and depth.item() == pytest.approx(0.5 * math.sqrt(2))


def test_max_range_stops_the_walk():
    occ = _empty()
    occ[6, 2, 1] = 4
    args = (occ, torch.tensor([[0.5, 2.5, 1.5]]), torch.tensor([[1.0, 0.0, 0.0]]))
    assert first_hits(*args, **UNIT, max_range=5.6)[0].item() == 4  # voxel 6 entered at 5.5
    assert first_hits(*args, **UNIT, max_range=5.5)[0].item() == FREE


def test_origins_off_centre_and_outside_the_grid():
    occ = _empty()
    occ[:, :, 0] = 11  # ground
    origins = torch.tensor([[3.2, 1.7, 2.9], [5.0, 3.0, -2.0], [5.0, 3.0, 6.0], [-3.0, 3.0, 1.5]])
    directions = torch.tensor([[0.6, 0.0, -0.8], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],
                               [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    labels, depth = first_hits(occ, origins, directions, **UNIT)
    ref_labels, ref_depth = _reference_hits(occ, origins, directions, **UNIT)
    np.testing.assert_array_equal(labels.numpy(), ref_labels)
    np.testing.assert_allclose(depth.numpy(), ref_depth, rtol=0, atol=1e-9)
    # from below the grid, straight up: ground voxel z in [0, 1) is left at z = 1, 3 m away
    assert labels[1, 1].item() == 11 and depth[1, 1].item() == pytest.approx(3.0)
    assert labels[2, 2].item() == 11 and depth[2, 2].item() == pytest.approx(6.0)
    assert labels[1, 2].item() == FREE and labels[3, 3].item() == FREE  # pointing away
    assert labels[3, 4].item() == FREE  # enters at x = 0, crosses free space, leaves


@pytest.mark.parametrize('device', DEVICES)
def test_random_grids_match_the_per_ray_reference(device):
    gen = torch.Generator().manual_seed(0)
    shape, voxel_size = (12, 10, 5), (0.4, 0.5, 0.3)
    pc_range = [-2.0, 1.0, -0.5, -2.0 + 4.8, 1.0 + 5.0, -0.5 + 1.5]
    occ = torch.randint(0, 18, shape, generator=gen)
    occ[torch.rand(shape, generator=gen) < 0.75] = FREE
    origins = torch.tensor([[0.37, 3.21, 0.41], [-1.9, 1.05, -0.45], [0.4, 3.5, 2.0]])
    random_dirs = torch.nn.functional.normalize(
        torch.randn(60, 3, generator=gen, dtype=torch.float64), dim=1)
    axes = torch.eye(3, dtype=torch.float64)
    directions = torch.cat((generate_rays(24), random_dirs, axes, -axes))
    labels, depth = first_hits(
        occ.to(device),
        origins.to(device),
        directions.to(device),
        voxel_size=voxel_size,
        pc_range=pc_range,
        free_label=FREE)
    ref_labels, ref_depth = _reference_hits(occ, origins, directions, voxel_size, pc_range, FREE)
    np.testing.assert_array_equal(labels.cpu().numpy(), ref_labels)
    np.testing.assert_allclose(depth.cpu().numpy(), ref_depth, rtol=0, atol=1e-9)
    assert (ref_labels != FREE).mean() > 0.3 and (ref_labels == FREE).mean() > 0.05
    stacked_labels, stacked_depth = first_hits(
        torch.stack((occ, torch.flip(occ, [0]))).to(device),
        origins,
        directions,
        voxel_size=voxel_size,
        pc_range=pc_range,
        free_label=FREE)
    assert torch.equal(stacked_labels[0], labels)
    torch.testing.assert_close(stacked_depth[0], depth, equal_nan=True)


def _reference_stats(pred, gt, origins, directions, voxel_size, pc_range, thresholds):
    """SparseOcc's ``calc_rayiou`` counting, ray by ray on the reference hits."""
    gt_hits = _reference_hits(gt, origins, directions, voxel_size, pc_range, FREE)
    pred_hits = _reference_hits(pred, origins, directions, voxel_size, pc_range, FREE)
    tp, gt_count, pred_count = np.zeros((len(thresholds), 18),
                                        int), np.zeros(18, int), np.zeros(18, int)
    for g, d_g, p, d_p in zip(*(a.reshape(-1) for a in (*gt_hits, *pred_hits))):
        if g in (FREE, 255):
            continue
        gt_count[g] += 1
        pred_count[p] += 1
        for j, t in enumerate(thresholds):
            tp[j, g] += int(p == g and abs(d_p - d_g) < t)
    return dict(tp=tp, gt=gt_count, pred=pred_count)


@pytest.mark.parametrize('device', DEVICES)
def test_ray_iou_stats_match_the_reference_on_random_grids(device):
    gen = torch.Generator().manual_seed(1)
    shape, geometry = (10, 6, 4), dict(voxel_size=1.0, pc_range=[0, 0, 0, 10, 6, 4])
    gt = torch.randint(0, 18, shape, generator=gen)
    gt[torch.rand(shape, generator=gen) < 0.8] = FREE
    gt[0, 0, 0] = 255
    shifted = torch.where(torch.rand(shape, generator=gen) < 0.5, gt.roll(1, dims=0), gt)
    noise = torch.randint(0, 18, shape, generator=gen)
    pred = torch.where(torch.rand(shape, generator=gen) < 0.1, noise, shifted)  # depth errors
    pred[pred == 255] = 3
    origins = torch.tensor([[2.3, 2.6, 1.7], [7.9, 4.1, 0.6]])
    directions = generate_rays(36)
    stats = ray_iou_stats(
        pred.to(device),
        gt.to(device),
        origins,
        directions,
        num_classes=18,
        free_label=FREE,
        thresholds=(0.5, 1.0, 2.0),
        **geometry)
    expected = _reference_stats(
        pred, gt, origins, directions, thresholds=(0.5, 1.0, 2.0), **geometry)
    for key in ('tp', 'gt', 'pred'):
        np.testing.assert_array_equal(stats[key], expected[key], err_msg=key)
    assert stats['gt'].sum() > 100 and stats['tp'][0].sum() < stats['tp'][-1].sum()


@pytest.mark.parametrize('device', DEVICES)
def test_ray_iou_by_hand(device):
    gt, pred = _empty(), _empty()
    gt[6, 2, 1] = pred[7, 2, 1] = 4  # car: GT 5.5 m away, prediction 6.5 m: error 1 m
    gt[0, 2, 1] = 2  # behind the origin: the prediction misses it
    pred[1, 5, 1] = 9  # a GT miss along +y: that ray is dropped, its hit never counted
    gt[3, 0, 3] = 255  # unknown in the GT along -y: dropped
    origins = torch.tensor([[1.5, 2.5, 1.5], [3.5, 2.5, 3.5]])
    directions = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0,
                                                                                    0.0]])
    stats = ray_iou_stats(
        pred.to(device), gt.to(device), origins, directions, num_classes=18, **UNIT)
    # origin 0: +x TP of car at 2 and 4 m, -x GT bicycle vs predicted miss, +y and -y dropped;
    # origin 1 (x = 3.5, z = 3.5): -y hits the unknown voxel (dropped), the others miss
    expected_gt, expected_pred = np.zeros(18, int), np.zeros(18, int)
    expected_gt[[2, 4]] = 1
    expected_pred[[4, FREE]] = 1
    np.testing.assert_array_equal(stats['gt'], expected_gt)
    np.testing.assert_array_equal(stats['pred'], expected_pred)
    np.testing.assert_array_equal(stats['tp'][:, 4], [0, 1, 1])  # |1 m| < t is strict
    assert stats['tp'].sum() == 2
    scores = ray_iou_scores(stats, free_label=FREE)
    assert scores['ray_iou@1'] == pytest.approx(0.0)  # car 0 / (1 + 1 - 0), bicycle 0 / 1
    assert scores['ray_iou@2'] == pytest.approx(0.5)  # car 1 / (1 + 1 - 1), bicycle 0
    assert scores['ray_iou@4'] == pytest.approx(0.5)
    assert scores['ray_iou'] == pytest.approx(1 / 3)
    assert np.isnan(scores['per_class'][:, 0]).all() and np.isnan(scores['per_class'][:,
                                                                                      FREE]).all()


def test_ray_iou_scores_equal_sparseocc_formula():
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 50, 18)
    pred = rng.integers(0, 50, 18)
    gt[[3, 8, FREE]], pred[[3, FREE]] = 0, [0, 40]  # class 3 absent, class 8 predicted only
    tp = np.stack([np.minimum(gt, pred) // d for d in (3, 2, 1)])
    tp[:, FREE] = 0
    scores = ray_iou_scores(dict(tp=tp, gt=gt, pred=pred), free_label=FREE)
    with np.errstate(divide='ignore', invalid='ignore'):
        iou_list = [(tp[j] / (gt + pred - tp[j]))[:-1] for j in range(3)]  # main_rayiou
    assert scores['ray_iou'] == pytest.approx(np.nanmean(iou_list))
    for j, t in enumerate((1, 2, 4)):
        assert scores[f'ray_iou@{t}'] == pytest.approx(np.nanmean(iou_list[j]))
    np.testing.assert_allclose(scores['per_class'][:, :-1], np.stack(iou_list))


def test_perfect_prediction_scores_one():
    occ = _empty()
    occ[:, :, 0] = 11
    occ[5:7, 2:4, 1:3] = 4
    stats = ray_iou_stats(occ, occ.clone(), torch.tensor([[2.5, 2.5, 2.5]]), num_classes=18, **UNIT)
    scores = ray_iou_scores(stats, free_label=FREE)
    assert scores['ray_iou'] == 1.0 and stats['gt'][[4, 11]].min() > 0


@pytest.mark.parametrize('pred, gt, match', [
    (np.full((10, 6, 4), 255), np.full((10, 6, 4), FREE), r'pred must hold .* \[0, 18\)'),
    (np.full((10, 6, 4), FREE), np.full((10, 6, 4), 30), r'gt must hold .* or 255'),
    (np.full((10, 6, 4), FREE), np.full((10, 6, 3), FREE), 'must be the same'),
])
def test_ray_iou_stats_reject_bad_labels(pred, gt, match):
    with pytest.raises(ValueError, match=match):
        ray_iou_stats(
            torch.from_numpy(pred), torch.from_numpy(gt), torch.zeros(1, 3), num_classes=18, **UNIT)


def test_first_hits_rejects_mismatched_geometry_and_float_grids():
    with pytest.raises(ValueError, match='does not give the grid shape'):
        first_hits(
            _empty(),
            torch.zeros(1, 3),
            torch.eye(3),
            voxel_size=0.5,
            pc_range=UNIT['pc_range'],
            free_label=FREE)
    with pytest.raises(ValueError, match='integer labels'):
        first_hits(_empty().float(), torch.zeros(1, 3), torch.eye(3), **UNIT)
