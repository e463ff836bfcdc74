"""Occ3DNuScenesDataset and its RayIoU origins, on hand-made poses and on the synthetic world in
the Occ3D layout (tools/make_demo_data.py --format occ3d)."""
import contextlib
import io
import logging
import os.path as osp
import pickle

import numpy as np
import pytest
import torch
from mmengine.logging import MMLogger

from projects.spot_occ.datasets import (OCC3D_TRAIN_CLASSES, CorruptFileError, LoadDepthFromPoints,
                                        LoadMultiViewImages, LoadOcc3DOccupancy,
                                        Occ3DNuScenesDataset, PackOccInputs, load_occ3d_labels,
                                        occ3d_to_train_ids)
from projects.spot_occ.datasets.occ3d_nuscenes_dataset import ray_origins
from projects.spot_occ.datasets.transforms import ImageAugmentation
from tests.conftest import REPO_ROOT
from tools import make_demo_data

GRID = (100, 100, 16)  # +-20 m at 0.4 m, the demo config's grid
FRAMES = 3
DEMO_CONFIG = osp.join(REPO_ROOT, 'configs', 'spot_occ_occ3d_demo.py')


def _poses(xs, yaw=0.0):
    """(T, 4, 4) ego -> global poses at (x, 0, 0) with one yaw."""
    poses = np.tile(np.eye(4), (len(xs), 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    poses[:, :2, :2] = [[c, -s], [s, c]]
    poses[:, 0, 3] = xs
    return poses


def test_ray_origins_are_the_lidars_in_range_evenly_subsampled():
    lidar2ego = np.tile(np.eye(4), (12, 1, 1))
    lidar2ego[:, :3, 3] = [1.0, 0.0, 2.0]
    ego2global = _poses(np.arange(12) * 4.0)  # LiDARs at global x = 1, 5, ..., 45
    first = ray_origins(ego2global, lidar2ego, 0)
    # |x| < 39 keeps x = 1 .. 37 (10 frames); 8 of them evenly spaced in time
    kept = np.arange(1.0, 39.0, 4.0)[np.round(np.linspace(0, 9, 8)).astype(int)]
    np.testing.assert_allclose(first, np.c_[kept, np.zeros(8), np.full(8, 2.0)])
    assert first.dtype == np.float32
    middle = ray_origins(ego2global, lidar2ego, 5)  # all 12 within range of x = 20
    assert len(middle) == 8 and np.abs(middle[:, :2]).max() < 39
    np.testing.assert_allclose(middle[[0, -1], 0], [1.0 - 20.0, 45.0 - 20.0])
    np.testing.assert_allclose(
        ray_origins(ego2global, lidar2ego, 0, max_origins=20)[:, 0], np.arange(1.0, 39.0, 4.0))


def test_ray_origins_are_in_the_current_ego_frame():
    lidar2ego = np.tile(np.eye(4), (2, 1, 1))
    lidar2ego[:, :3, 3] = [0.5, 0.0, 1.8]
    ego2global = _poses([0.0, 30.0])
    ego2global[1, :2, :2] = [[0.0, -1.0], [1.0, 0.0]]  # the second ego faces +y
    np.testing.assert_allclose(
        ray_origins(ego2global, lidar2ego, 0), [[0.5, 0.0, 1.8], [30.0, 0.5, 1.8]], atol=1e-6)
    # seen from the second ego, the first LiDAR is 29.5 m behind along its x, i.e. at +y
    np.testing.assert_allclose(
        ray_origins(ego2global, lidar2ego, 1), [[0.0, 29.5, 1.8], [0.5, 0.0, 1.8]], atol=1e-6)
    lidar2ego[1, 0, 3] = 45.0
    with pytest.raises(ValueError, match='LiDAR of frame 1 stands at'):
        ray_origins(ego2global, lidar2ego, 1)


@pytest.fixture(scope='module')
def world(tmp_path_factory):
    """Two train and one val drives of FRAMES frames, +-20 m, 32x96 images."""
    out = str(tmp_path_factory.mktemp('occ3d_world'))
    with contextlib.redirect_stdout(io.StringIO()):
        make_demo_data.main([
            '--out', out, '--format', 'occ3d', '--num-train', '2', '--num-val', '1', '--grid',
            *map(str, GRID), '--img-size', '32', '96', '--azimuth', '256', '--occ3d-range-scale',
            '0.5', '--occ3d-frames',
            str(FRAMES)
        ])
    return osp.join(out, 'occ3d')


def _dataset(root, train_mask='camera', ann_file='occ_infos_temporal_train.pkl', **kwargs):
    pipeline = [
        LoadMultiViewImages(num_cameras=6),
        ImageAugmentation(final_size=(32, 96), is_train=False),
        LoadOcc3DOccupancy(train_mask=train_mask, grid_size=GRID),
        LoadDepthFromPoints(num_features=5, min_depth=1.0, max_depth=31.0),
        PackOccInputs(),
    ]
    return Occ3DNuScenesDataset(
        ann_file=ann_file,
        data_root=root,
        occ_root=osp.join(root, 'gts'),
        pipeline=pipeline,
        **kwargs)


@contextlib.contextmanager
def _logged(level=logging.INFO):
    records = []
    handler = logging.Handler(level)
    handler.emit = lambda record: records.append(record.getMessage())
    logger = MMLogger.get_current_instance()
    logger.addHandler(handler)
    try:
        yield records
    finally:
        logger.removeHandler(handler)


def test_one_sample_keys_shapes_and_dtypes(world):
    dataset = _dataset(world)
    assert len(dataset) == 2 * FRAMES and dataset.metainfo['classes'] == OCC3D_TRAIN_CLASSES
    item = dataset[1]
    img, sample = item['inputs']['img'], item['data_samples']
    assert img.dtype == torch.uint8 and img.shape == (6, 3, 32, 96)
    assert sample.gt_occ.dtype == torch.uint8 and sample.gt_occ.shape == GRID
    for key in ('gt_mask_camera', 'gt_mask_lidar'):
        assert sample.get(key).dtype == torch.bool and sample.get(key).shape == GRID
    assert sample.gt_depth.shape == (6, 32, 96) and (sample.gt_depth > 0).sum() > 20
    for key in ('cam2img', 'cam2lidar', 'lidar2img', 'img_aug_matrix'):
        assert sample.metainfo[key].dtype == np.float32 and sample.metainfo[key].shape == (6, 4, 4)
    origins = sample.ray_origins
    assert origins.dtype == np.float32 and origins.ndim == 2 and origins.shape[1] == 3
    assert 1 <= len(origins) <= 8 and np.abs(origins[:, :2]).max() < 39.0
    assert sample.token == dataset.get_data_info(1)['token']
    # the GT is the file's in train ids, 255 outside mask_camera (train_mask='camera')
    labels = load_occ3d_labels(dataset.get_data_info(1)['occ_path'], GRID)
    expected = np.where(labels['mask_camera'], occ3d_to_train_ids(labels['semantics']), 255)
    np.testing.assert_array_equal(sample.gt_occ.numpy(), expected)
    np.testing.assert_array_equal(sample.gt_mask_camera.numpy(), labels['mask_camera'])


def test_origins_are_the_scene_lidars(world):
    dataset = _dataset(world)
    infos = [dataset.get_data_info(i) for i in range(len(dataset))]
    for info in infos:
        scene = [other for other in infos if other['scene_token'] == info['scene_token']]
        assert len(scene) == FRAMES
        lidars = np.stack([other['ego2global'] @ other['lidar2grid'] for other in scene])
        expected = (np.linalg.inv(info['ego2global']) @ lidars)[:, :3, 3]  # (FRAMES, 3)
        np.testing.assert_allclose(info['ray_origins'], expected, atol=1e-5)
    # the synthetic ego drives 2.5 m a frame: the origins of the first frame are 2.5 m apart
    steps = np.linalg.norm(np.diff(infos[0]['ray_origins'], axis=0), axis=1)
    np.testing.assert_allclose(steps, 2.5, atol=1e-4)


def test_cameras_are_in_the_ego_frame(world):
    with open(osp.join(world, 'occ_infos_temporal_train.pkl'), 'rb') as file:
        raw = pickle.load(file)['infos'][0]
    info = _dataset(world).get_data_info(0)
    cam = raw['cams']['CAM_FRONT']
    np.testing.assert_allclose(
        info['cam2lidar'][0, :3, 3], cam['sensor2ego_translation'], atol=1e-5)
    np.testing.assert_allclose(
        info['lidar2img'][0] @ info['cam2lidar'][0], info['cam2img'][0], atol=1e-4)
    np.testing.assert_allclose(info['lidar2grid'][:3, 3], raw['lidar2ego_translation'])
    assert info['occ_path'] == osp.join(world, 'gts', raw['scene_name'], raw['token'], 'labels.npz')


def test_train_mask_is_logged_at_build_time(world):
    with _logged() as records:
        _dataset(world, train_mask='camera')
    assert any("train_mask='camera': GT voxels outside mask_camera are 255" in r for r in records)
    with _logged() as records:
        _dataset(world, train_mask='none')
    assert any("train_mask='none': every GT voxel is supervised" in r for r in records)
    none = _dataset(world, train_mask='none', ann_file='occ_infos_temporal_val.pkl')
    assert not (none[0]['data_samples'].gt_occ == 255).any()


def _rewrite(world, tmp_path, edit):
    with open(osp.join(world, 'occ_infos_temporal_val.pkl'), 'rb') as file:
        content = pickle.load(file)
    for info in content['infos']:
        edit(info)
    path = str(tmp_path / 'infos.pkl')
    with open(path, 'wb') as file:
        pickle.dump(content, file)
    return path


def test_reads_the_challenge_layout(world, tmp_path):
    """The Occ3D challenge's pkls: paths under ./data/nuscenes/, no scene_name."""

    def challenge(info):
        del info['scene_name']
        info['lidar_path'] = './data/nuscenes/' + info['lidar_path']
        for cam in info['cams'].values():
            cam['data_path'] = './data/nuscenes/' + cam['data_path']

    path = _rewrite(world, tmp_path, challenge)
    ours = _dataset(world, ann_file='occ_infos_temporal_val.pkl').get_data_info(0)
    theirs = _dataset(world, ann_file=path).get_data_info(0)
    for key in ('occ_path', 'img_paths', 'lidar_path', 'scene_name'):
        assert theirs[key] == ours[key], key
    np.testing.assert_array_equal(theirs['ray_origins'], ours['ray_origins'])


@pytest.mark.parametrize('edit, message', [
    (lambda info: info.pop('ego2global_rotation'), r"lacks \['ego2global_rotation'\]"),
    (lambda info: info.update(lidar2ego_translation=[0., np.nan, 1.]), 'lidar2ego_translation '
     'holds NaN'),
    (lambda info: info.update(ego2global_rotation=[0., 0., 0., 0.]), 'is not a quaternion'),
    (lambda info: [info.pop('scene_name'), info.pop('occ_gt_path')], 'neither scene_name nor'),
    (lambda info: info['cams'].pop('CAM_BACK'), 'has no camera CAM_BACK'),
])
def test_bad_infos_name_the_file_and_the_sample(world, tmp_path, edit, message):
    path = _rewrite(world, tmp_path, edit)
    with pytest.raises(CorruptFileError, match=message) as err:
        _dataset(world, ann_file=path)
    assert str(err.value).startswith(f'{path}: sample 0')


def test_the_demo_config_builds_the_dataset_on_the_synthetic_world(world):
    from mmdet3d.registry import DATASETS
    from mmengine.config import Config
    from mmengine.registry import DefaultScope
    cfg = Config.fromfile(DEMO_CONFIG)
    with DefaultScope.overwrite_default_scope('mmdet3d'):
        for loader in ('train_dataloader', 'val_dataloader'):
            dataset = DATASETS.build(
                dict(cfg[loader].dataset, data_root=world, occ_root=osp.join(world, 'gts')))
            sample = dataset[0]['data_samples']
            assert dataset.metainfo['classes'] == tuple(cfg.class_names)
            assert sample.gt_occ.shape == tuple(cfg.occ_size) and sample.gt_occ.dtype == torch.uint8
            assert sample.gt_mask_camera.dtype == torch.bool
            assert sample.gt_mask_lidar.shape == tuple(cfg.occ_size)
            assert dataset[0]['inputs']['img'].shape == (6, 3, *cfg.input_size)
            origins = sample.ray_origins
            assert origins.dtype == np.float32 and 1 <= len(origins) <= 8
            assert np.abs(origins[:, :2]).max() < 39.0
            masked = (sample.gt_occ == 255).any()
            assert masked if loader == 'train_dataloader' else not masked
