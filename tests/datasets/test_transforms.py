"""Pipeline transforms, on hand-made data and on the real nuScenes / KITTI samples."""
import os.path as osp
import pickle

import cv2
import numpy as np
import pytest
import torch

from projects.spot_occ.datasets.transforms import (BEVAugmentation, ImageAugmentation,
                                                   LoadDepthFromPoints, LoadMultiViewImages,
                                                   LoadOccupancyGT, PackOccInputs)
from projects.spot_occ.datasets.transforms.geometry import pixels_to_lidar, project_points
from tests.conftest import REAL_SAMPLES  # noqa: E402

REAL = REAL_SAMPLES
NUS_JPG = osp.join(
    REAL, 'nuscenes/samples/CAM_BACK_LEFT/'
    'n015-2018-07-18-11-07-57+0800__CAM_BACK_LEFT__1531883530447423.jpg')
NUS_BIN = osp.join(
    REAL, 'nuscenes/samples/LIDAR_TOP/'
    'n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470948018.pcd.bin')
NUS_CAMERAS = ('CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT', 'CAM_BACK', 'CAM_BACK_LEFT',
               'CAM_BACK_RIGHT')


def _write_image(path, height, width, dot=None):
    image = np.full((height, width, 3), 40, np.uint8)
    if dot is not None:
        cv2.circle(image, dot, 6, (255, 255, 255), -1)
    cv2.imwrite(str(path), image)
    return str(path)


def _results(img_paths, lidar2img=None):
    num = len(img_paths)
    lidar2img = np.tile(np.eye(4), (num, 1, 1)) if lidar2img is None else lidar2img
    return dict(
        img_paths=img_paths,
        sample_idx=0,
        cam2img=np.tile(np.eye(4), (num, 1, 1)),
        cam2lidar=np.tile(np.eye(4), (num, 1, 1)),
        lidar2img=lidar2img,
        bda_matrix=np.eye(4, dtype=np.float32))


def test_load_images_rgb_and_errors(tmp_path):
    path = tmp_path / 'a.png'
    image = np.zeros((5, 7, 3), np.uint8)
    image[..., 2] = 200  # red in BGR
    cv2.imwrite(str(path), image)
    results = LoadMultiViewImages(num_cameras=1)(_results([str(path)]))
    assert results['img'][0][0, 0].tolist() == [200, 0, 0]
    assert results['img_aug_matrix'].shape == (1, 4, 4) and results['ori_shape'] == [(5, 7)]
    with pytest.raises(ValueError, match='expected 2'):
        LoadMultiViewImages(num_cameras=2)(_results([str(path)]))
    with pytest.raises(FileNotFoundError, match='missing.png'):
        LoadMultiViewImages(num_cameras=1)(_results([str(tmp_path / 'missing.png')]))


def test_train_augmentation_dot_follows_matrix(tmp_path):
    dot = (1000, 500)
    paths = [_write_image(tmp_path / f'{i}.png', 900, 1600, dot) for i in range(3)]
    results = LoadMultiViewImages(num_cameras=3)(_results(paths))
    np.random.seed(3)
    results = ImageAugmentation(final_size=(256, 704), is_train=True, flip_ratio=0.5)(results)
    for image, aug in zip(results['img'], results['img_aug_matrix']):
        assert image.shape == (256, 704, 3)
        rows, cols = np.nonzero(image[..., 0] > 150)
        expected = (aug @ [dot[0], dot[1], 5., 1.])[:2]
        np.testing.assert_allclose([cols.mean(), rows.mean()], expected, atol=1.0)


def test_test_augmentation_is_plain_resize_and_bottom_crop(tmp_path):
    results = LoadMultiViewImages(num_cameras=1)(
        _results([_write_image(tmp_path / 'a.png', 900, 1600)]))
    results = ImageAugmentation(final_size=(256, 704), is_train=False)(results)
    aug = results['img_aug_matrix'][0]
    scale = 704 / 1600
    np.testing.assert_allclose(np.diag(aug)[:2], [scale, scale], rtol=1e-6)
    assert aug[0, 1] == 0 and aug[1, 0] == 0
    # the bottom row of the original lands on the bottom row of the output
    assert abs((aug @ [0., 899., 1., 1.])[1] - 255.) < 1.
    with pytest.raises(RuntimeError, match='before LoadDepthFromPoints'):
        ImageAugmentation(final_size=(256, 704), is_train=False)(dict(results, gt_depth=0))


def test_bev_augmentation_flips_grid_and_matrix():
    grid = np.zeros((4, 6, 2), np.uint8)
    grid[0, 1, 0] = 3
    pcr = [-2., -3., 0., 2., 3., 2.]
    results = BEVAugmentation(
        point_cloud_range=pcr, flip_x_ratio=1., flip_y_ratio=1.)(
            dict(gt_occ=grid, bda_matrix=np.eye(4, dtype=np.float32)))
    assert results['gt_occ'][3, 4, 0] == 3
    np.testing.assert_allclose(np.diag(results['bda_matrix']), [-1, -1, 1, 1])
    off = BEVAugmentation(point_cloud_range=pcr)(dict(gt_occ=grid, bda_matrix=np.eye(4)))
    np.testing.assert_array_equal(off['bda_matrix'], np.eye(4))
    assert off['gt_occ'] is grid
    with pytest.raises(RuntimeError, match='before BEVAugmentation'):
        LoadOccupancyGT()(dict(occ_path='x.npy', bda_matrix=results['bda_matrix']))


def test_load_occupancy_gt_by_extension(tmp_path):
    np.save(str(tmp_path / 'o.npy'), np.array([[1, 2, 3, 4]]))
    results = LoadOccupancyGT(grid_size=(4, 4, 2))(dict(occ_path=str(tmp_path / 'o.npy')))
    assert results['gt_occ'][3, 2, 1] == 4
    np.zeros(32, np.uint16).tofile(str(tmp_path / 'k.label'))
    np.full(4, 255, np.uint8).tofile(str(tmp_path / 'k.invalid'))
    results = LoadOccupancyGT(
        dataset='kitti', grid_size=(4, 4, 2))(
            dict(occ_path=str(tmp_path / 'k.label'), occ_invalid_path=str(tmp_path / 'k.invalid')))
    assert (results['gt_occ'] == 255).all()
    with pytest.raises(ValueError, match='built for'):
        LoadOccupancyGT(dataset='kitti')(dict(occ_path=str(tmp_path / 'o.npy')))
    with pytest.raises(ValueError, match='extension'):
        LoadOccupancyGT()(dict(occ_path='a.txt'))
    with pytest.raises(ValueError, match='no occupancy labels'):
        LoadOccupancyGT()(dict(occ_path=None, sample_idx=3))


def _nus_cameras():
    with open(osp.join(REAL, 'nuscenes/nus_info.pkl'), 'rb') as file:
        info = pickle.load(file)['data_list'][0]
    lidar2img, cam2img, cam2lidar = [], [], []
    for cam in NUS_CAMERAS:
        intrinsic = np.eye(4)
        intrinsic[:3, :3] = info['images'][cam]['cam2img']
        lidar2cam = np.asarray(info['images'][cam]['lidar2cam'])
        cam2img.append(intrinsic)
        cam2lidar.append(np.linalg.inv(lidar2cam))
        lidar2img.append(intrinsic @ lidar2cam)
    return np.stack(cam2img), np.stack(cam2lidar), np.stack(lidar2img)


def test_real_nuscenes_image_augmented_to_input_size():
    results = LoadMultiViewImages(num_cameras=1)(_results([NUS_JPG]))
    assert results['img'][0].shape == (900, 1600, 3)
    for is_train in (True, False):
        out = ImageAugmentation(final_size=(256, 704), is_train=is_train)(dict(results))
        assert out['img'][0].shape == (256, 704, 3) and out['img'][0].std() > 10


def test_real_nuscenes_points_project_into_cameras(tmp_path):
    cam2img, cam2lidar, lidar2img = _nus_cameras()
    paths = [_write_image(tmp_path / f'{cam}.jpg', 900, 1600) for cam in NUS_CAMERAS]
    results = _results(paths, lidar2img)
    results.update(cam2img=cam2img, cam2lidar=cam2lidar, lidar_path=NUS_BIN)
    results = LoadMultiViewImages(num_cameras=6)(results)
    results = ImageAugmentation(final_size=(256, 704), is_train=False)(results)
    results = LoadDepthFromPoints(num_features=5, min_depth=0.5, max_depth=80.)(results)
    depth = results['gt_depth']
    assert depth.shape == (6, 256, 704) and (depth >= 0).all()
    points = np.fromfile(NUS_BIN, np.float32).reshape(-1, 5)
    # the 100 stored points lie left of the car (lidar x < 0): none reaches CAM_FRONT
    assert not depth[0].any() and np.count_nonzero(depth[4]) > 30  # CAM_BACK_LEFT
    total = 0
    for cam in range(6):
        uvd = project_points(points, lidar2img[cam], results['img_aug_matrix'][cam])
        seen = ((uvd[:, 2] > 0.5) & (uvd[:, 2] < 80) & (uvd[:, 0] > -0.5) & (uvd[:, 0] < 703.5)
                & (uvd[:, 1] > -0.5) & (uvd[:, 1] < 255.5))
        total += seen.sum()
        assert np.count_nonzero(depth[cam]) <= seen.sum()
    assert 0 < np.count_nonzero(depth) <= total <= len(points)


def test_real_kitti_depth_map_inverts_to_the_points():
    with open(osp.join(REAL, 'kitti/training/calib/000000.pkl'), 'rb') as file:
        calib = pickle.load(file)
    cam2img, lidar2cam = np.asarray(calib['cam2img']), np.asarray(calib['lidar2cam'])
    np.testing.assert_allclose(cam2img @ lidar2cam, calib['lidar2img'], rtol=1e-5, atol=1e-4)
    results = _results([osp.join(REAL, 'kitti/training/image_2/000000.png')],
                       (cam2img @ lidar2cam)[None])
    results.update(lidar_path=osp.join(REAL, 'kitti/training/velodyne/000000.bin'))
    results = LoadMultiViewImages(num_cameras=1)(results)
    assert results['img'][0].shape == (370, 1224, 3)
    np.random.seed(0)
    results = ImageAugmentation(final_size=(384, 1280), is_train=True)(results)
    results = LoadDepthFromPoints(num_features=4, min_depth=1., max_depth=60.)(results)
    depth = results['gt_depth'][0]
    rows, cols = np.nonzero(depth)
    assert len(rows) > 50 and depth[rows, cols].min() > 1.
    uvd = np.stack([cols, rows, depth[rows, cols]], axis=1).astype(np.float64)
    lidar = pixels_to_lidar(uvd, results['lidar2img'][0], results['img_aug_matrix'][0], np.eye(4))
    points = np.fromfile(osp.join(REAL, 'kitti/training/velodyne/000000.bin'),
                         np.float32).reshape(-1, 4)[:, :3]
    nearest = np.linalg.norm(lidar[:, None] - points[None], axis=2).min(axis=1)
    # rounding to a pixel moves a point by under a pixel's footprint at its depth
    assert np.all(nearest < 0.01 * depth[rows, cols] + 0.05)


def test_depth_ignores_bda(tmp_path):
    path = _write_image(tmp_path / 'a.png', 48, 64)
    lidar2img = np.eye(4)
    lidar2img[:3, :3] = [[30., 32., 0.], [0., 24., 30.], [0., 1., 0.]]  # looks along +y
    points = np.array([[0., 5., 0., 1.], [1., 8., -1., 1.]], np.float32)
    points.tofile(str(tmp_path / 'p.bin'))
    maps = []
    for ratio in (0., 1.):
        results = _results([path], lidar2img[None])
        results.update(lidar_path=str(tmp_path / 'p.bin'), gt_occ=np.zeros((4, 4, 2), np.uint8))
        results = LoadMultiViewImages(num_cameras=1)(results)
        results = BEVAugmentation(
            point_cloud_range=[-1, -1, -1, 1, 1, 1], flip_x_ratio=ratio, flip_y_ratio=ratio)(
                results)
        maps.append(LoadDepthFromPoints(num_features=4)(results)['gt_depth'])
    np.testing.assert_array_equal(maps[0], maps[1])
    assert np.count_nonzero(maps[0]) == 2


def test_pack_produces_the_contract(tmp_path):
    paths = [_write_image(tmp_path / f'{i}.png', 20, 30) for i in range(2)]
    results = LoadMultiViewImages(num_cameras=2)(_results(paths))
    results = ImageAugmentation(final_size=(16, 24), is_train=False)(results)
    results.update(gt_occ=np.ones((4, 4, 2), np.uint8), gt_depth=np.zeros((2, 16, 24)), token='abc')
    packed = PackOccInputs()(results)
    img, sample = packed['inputs']['img'], packed['data_samples']
    assert img.dtype == torch.uint8 and img.shape == (2, 3, 16, 24)
    assert sample.gt_occ.dtype == torch.uint8 and sample.gt_occ.shape == (4, 4, 2)
    assert sample.gt_depth.dtype == torch.float32 and sample.gt_depth.shape == (2, 16, 24)
    for key in ('cam2img', 'cam2lidar', 'lidar2img', 'img_aug_matrix'):
        assert sample.metainfo[key].dtype == np.float32 and sample.metainfo[key].shape == (2, 4, 4)
    assert sample.bda_matrix.shape == (4, 4) and sample.img_shape == (16, 24)
    assert sample.sample_idx == 0 and sample.token == 'abc'
    assert 'gt_occ' in sample.to_dict()
    del results['bda_matrix']
    with pytest.raises(KeyError, match='bda_matrix'):
        PackOccInputs()(results)
