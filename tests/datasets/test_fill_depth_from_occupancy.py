"""FillDepthFromOccupancy and occupancy_ray_depths on a hand-made grid with a wall.

The camera stands at the lidar origin looking along +x (the KITTI rig), 16 x 32 pixels, focal
20: pixel (u, v) at depth d is the lidar point (d, -(u - 15.5) d / 20, -(v - 7.5) d / 20).
"""
import numpy as np
import pytest
import torch

from projects.spot_occ.datasets.transforms import BEVAugmentation, FillDepthFromOccupancy
from projects.spot_occ.datasets.transforms.geometry import (RAY_FREE, RAY_HIT, RAY_UNKNOWN,
                                                            occupancy_ray_depths)
from projects.spot_occ.models.view_transformers.lss_functional import depth_bin_targets

RANGE = [0., -8., -2., 16., 8., 2.]  # 0.5 m voxels: (32, 32, 8)
IMG_HW = (16, 32)
WALL_X = 10.0  # the wall's near face


def _lidar2img():
    intrinsics = np.array([[20., 0., 15.5], [0., 20., 7.5], [0., 0., 1.]])
    lidar2cam = np.array([[0., -1., 0.], [0., 0., -1.], [1., 0., 0.]])
    matrix = np.eye(4)
    matrix[:3, :3] = intrinsics @ lidar2cam
    return matrix


def _grid():
    """A wall (label 13) at x in [10, 10.5), |y| < 2, z < 1; an unknown slab at x in [6, 6.5),
    y in [1, 2) in front of part of it."""
    grid = np.zeros((32, 32, 8), np.uint8)
    grid[20, 12:20, :6] = 13
    grid[12, 18:20, :6] = 255
    return grid


def _results(gt_depth=None):
    return dict(
        sample_idx=7,
        gt_occ=_grid(),
        gt_depth=np.zeros((1, *IMG_HW), np.float32) if gt_depth is None else gt_depth,
        lidar2img=_lidar2img()[None],
        img_aug_matrix=np.eye(4)[None],
        bda_matrix=np.eye(4, dtype=np.float32))


def _pixel_at(y, z, depth):
    """The pixel (u, v) whose ray passes through lidar (depth, y, z)."""
    return 15.5 - 20. * y / depth, 7.5 - 20. * z / depth


def test_ray_depths_hit_the_wall_stop_at_unknown_and_pass_free():
    uv = np.array([
        _pixel_at(0., 0., WALL_X),  # the wall's centre
        _pixel_at(-1.5, -1.5, WALL_X),  # its lower right part
        _pixel_at(1.5, 0., 6.2),  # behind the unknown slab
        _pixel_at(0., 1.9, 5.0),  # above the wall: leaves the grid through its top
        _pixel_at(-6., 0., 12.),  # beside the wall: leaves through the far side
    ])
    depth, outcome = occupancy_ray_depths(_grid(), uv, _lidar2img(), np.eye(4), np.eye(4), RANGE,
                                          1.0, 30.0)
    assert outcome.tolist() == [RAY_HIT, RAY_HIT, RAY_UNKNOWN, RAY_FREE, RAY_FREE]
    np.testing.assert_allclose(depth[:2], WALL_X, rtol=1e-6)  # the depth of the wall's face
    assert np.all(depth[2:] == 0)


def test_fill_leaves_lidar_patches_and_fills_one_pixel_of_every_other():
    gt_depth = np.zeros((1, *IMG_HW), np.float32)
    gt_depth[0, 9, 14] = 4.0  # LiDAR depth in patch (2, 3) of 4 x 4 pixels
    fill = FillDepthFromOccupancy(
        point_cloud_range=RANGE, downsample=4, min_depth=1.0, max_depth=30.0, free_depth=29.5)
    out = fill(_results(gt_depth))

    def patches_of(depth_map):  # (H, W) -> (h, w, 4, 4)
        return depth_map.reshape(4, 4, 8, 4).transpose(0, 2, 1, 3)

    patches = patches_of(out['gt_depth'][0])
    np.testing.assert_array_equal(patches[2, 3], patches_of(gt_depth[0])[2, 3])
    others = np.ones((4, 8), bool)
    others[2, 3] = False
    # every other patch holds at most its centre pixel (2, 2), the rest stays 0
    centre = patches[..., 2, 2]
    patches_wo_centre = patches.copy()
    patches_wo_centre[..., 2, 2] = 0
    assert not patches_wo_centre[others].any()
    counts = out['depth_fill']
    assert counts['lidar'] == 1 and sum(counts.values()) == 32
    assert counts['hit'] == np.count_nonzero((centre > 0) & (centre < 29.5) & others)
    assert counts['free'] == np.count_nonzero(centre[others] == 29.5)
    assert counts['unknown'] == np.count_nonzero(centre[others] == 0)
    assert counts['hit'] and counts['free'] and counts['unknown']
    # the wall's hits are at its face; the depth loss takes every filled patch, the free ones in
    # the last of its 29 one-metre bins
    hits = centre[(centre > 0) & (centre < 29.5)]
    np.testing.assert_allclose(hits, WALL_X, rtol=1e-6)
    bins, valid = depth_bin_targets(
        torch.from_numpy(out['gt_depth'])[None], (1, 1, 29, 4, 8), 1.0, 1.0, 4)
    assert int(valid.sum()) == 32 - counts['unknown']
    assert bins[0, 0][torch.from_numpy(centre == 29.5)].eq(28).all()
    np.testing.assert_array_equal(_results(gt_depth)['gt_depth'], gt_depth)  # input untouched


def test_fill_follows_the_grid_flip():
    """The grid flipped left-right with its bda_matrix gives the same depths as unflipped."""
    fill = FillDepthFromOccupancy(
        point_cloud_range=RANGE, downsample=4, min_depth=1.0, max_depth=30.0, free_depth=29.5)
    plain = fill(_results())['gt_depth']
    flipped = BEVAugmentation(point_cloud_range=RANGE, flip_y_ratio=1.0)(_results())
    assert not np.allclose(flipped['bda_matrix'], np.eye(4))
    np.testing.assert_array_equal(fill(flipped)['gt_depth'], plain)
    assert np.count_nonzero(plain) > 0


def test_fill_without_free_depth_leaves_free_rays_empty():
    out = FillDepthFromOccupancy(
        point_cloud_range=RANGE, downsample=4, min_depth=1.0, max_depth=30.0)(
            _results())
    assert np.count_nonzero(out['gt_depth']) == out['depth_fill']['hit'] > 0


def test_fill_errors_name_the_problem():
    # 12 m is inside the grid on the rays that leave it through its far side (x = 16 m)
    short = FillDepthFromOccupancy(
        point_cloud_range=RANGE, downsample=4, min_depth=1.0, max_depth=30.0, free_depth=12.0)
    with pytest.raises(ValueError, match='free_depth 12.0 m lies inside the grid.*sample 7'):
        short(_results())
    fill = FillDepthFromOccupancy(
        point_cloud_range=RANGE, downsample=4, min_depth=1., max_depth=30.)
    results = _results()
    del results['gt_occ']
    with pytest.raises(KeyError, match="no 'gt_occ'.*after LoadDepthFromPoints"):
        fill(results)
    with pytest.raises(ValueError, match='not divisible by downsample 5'):
        FillDepthFromOccupancy(
            point_cloud_range=RANGE, downsample=5, min_depth=1., max_depth=30.)(
                _results())
    with pytest.raises(ValueError, match='min_depth < max_depth'):
        FillDepthFromOccupancy(point_cloud_range=RANGE, downsample=4, min_depth=3., max_depth=2.)


def test_ray_depths_agree_with_dense_sampling_on_random_grids():
    """The voxel walk against 20,000 samples per ray, on random sparse grids and oblique rays."""
    rng = np.random.default_rng(0)
    low = np.array(RANGE[:3])
    for _ in range(3):
        grid = np.where(rng.random((32, 32, 8)) < 0.01, 13, 0).astype(np.uint8)
        grid[rng.random(grid.shape) < 0.003] = 255
        uv = rng.uniform([0, 0], [32, 16], (64, 2))
        depth, outcome = occupancy_ray_depths(grid, uv, _lidar2img(), np.eye(4), np.eye(4), RANGE,
                                              1.0, 30.0)
        samples = np.linspace(1.0, 30.0, 20000)
        for (u, v), ray_depth, ray_outcome in zip(uv, depth, outcome):
            points = np.stack([samples, -(u - 15.5) * samples / 20, -(v - 7.5) * samples / 20], 1)
            index = np.floor((points - low) / 0.5).astype(int)
            inside = np.all((index >= 0) & (index < grid.shape), axis=1)
            labels = np.zeros(len(samples), int)
            labels[inside] = grid[tuple(index[inside].T)]
            stops = np.flatnonzero(labels)
            if not len(stops):
                assert ray_outcome == RAY_FREE
            elif labels[stops[0]] == 255:
                assert ray_outcome == RAY_UNKNOWN
            else:
                assert ray_outcome == RAY_HIT
                # the sample lies at most one sample spacing behind the face the walk found
                assert 0 <= samples[stops[0]] - ray_depth <= samples[1] - samples[0] + 1e-6
