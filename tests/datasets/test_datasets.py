"""The registered datasets on tiny hand-made dataset trees."""
import contextlib
import logging
import os
import os.path as osp
from types import SimpleNamespace

import cv2
import mmengine
import numpy as np
import pytest
import torch
from mmengine.dataset import pseudo_collate
from mmengine.logging import MMLogger

from projects.spot_occ.datasets import CorruptFileError, NuScenesOccDataset, SemanticKittiOccDataset
from projects.spot_occ.datasets.base_occ_dataset import read_skip_log
from projects.spot_occ.datasets.class_names import NUSCENES_CAMERAS
from projects.spot_occ.datasets.transforms import (BEVAugmentation, ImageAugmentation,
                                                   LoadDepthFromPoints, LoadMultiViewImages,
                                                   LoadOccupancyGT, PackOccInputs)
from projects.spot_occ.engine import SkippedSamplesHook

GRID = (8, 8, 4)


def _pipeline(dataset, num_cameras, num_features):
    # transform objects, not config dicts: building from dicts needs the mmdet3d registry
    # (see test_configs.py)
    return [
        LoadMultiViewImages(num_cameras=num_cameras),
        ImageAugmentation(final_size=(32, 64), is_train=True),
        LoadOccupancyGT(dataset=dataset, grid_size=GRID),
        BEVAugmentation(point_cloud_range=[-1, -1, -1, 1, 1, 1], flip_x_ratio=0.5),
        LoadDepthFromPoints(num_features=num_features),
        PackOccInputs(),
    ]


def _nus_info(root, index, occ_root):
    token, scene, lidar_token = f'sample{index}', 'scene0', f'lidar{index}'
    cams = {}
    for cam in NUSCENES_CAMERAS:
        rel = f'samples/{cam}/{index}.jpg'
        os.makedirs(osp.join(root, 'samples', cam), exist_ok=True)
        cv2.imwrite(osp.join(root, rel), np.full((45, 80, 3), 90, np.uint8))
        cams[cam] = dict(
            data_path=rel,
            cam_intrinsic=np.array([[40., 0, 40], [0, 40, 22], [0, 0, 1]]),
            sensor2lidar_rotation=np.array([[0., 0, 1], [-1, 0, 0], [0, -1, 0]]),
            sensor2lidar_translation=np.array([0., 0, 0]))
    rel = f'samples/LIDAR_TOP/{index}.bin'
    os.makedirs(osp.join(root, 'samples', 'LIDAR_TOP'), exist_ok=True)
    np.array([[5., 0., 0., 1., 0.]], np.float32).tofile(osp.join(root, rel))
    occ_dir = osp.join(occ_root, f'scene_{scene}', 'occupancy')
    os.makedirs(occ_dir, exist_ok=True)
    np.save(osp.join(occ_dir, f'{lidar_token}.npy'), np.array([[1, 2, 3, 4]]))
    return dict(token=token, lidar_path=rel, lidar_token=lidar_token, scene_token=scene, cams=cams)


@pytest.fixture
def nus_tree(tmp_path):
    root, occ_root = str(tmp_path / 'nuscenes'), str(tmp_path / 'occ')
    infos = [_nus_info(root, i, occ_root) for i in range(2)]
    mmengine.dump(dict(infos=infos, metainfo=dict(version='toy')), osp.join(root, 'infos.pkl'))
    return root, occ_root, infos


def test_nuscenes_dataset_item(nus_tree):
    root, occ_root, _ = nus_tree
    dataset = NuScenesOccDataset(
        ann_file='infos.pkl',
        data_root=root,
        occ_root=occ_root,
        pipeline=_pipeline('nuscenes', 6, 5))
    assert len(dataset) == 2 and dataset.metainfo['version'] == 'toy'
    info = dataset.get_data_info(1)
    assert info['occ_path'].endswith('scene_scene0/occupancy/lidar1.npy')
    assert info['img_paths'][2].endswith('samples/CAM_FRONT_LEFT/1.jpg')
    np.testing.assert_allclose(
        info['lidar2img'][0] @ info['cam2lidar'][0], info['cam2img'][0], atol=1e-5)
    item = dataset[0]
    sample = item['data_samples']
    assert item['inputs']['img'].shape == (6, 3, 32, 64)
    assert sample.gt_occ.shape == GRID and sample.gt_occ.dtype == torch.uint8
    assert int((sample.gt_occ == 4).sum()) == 1 and sample.gt_depth.shape == (6, 32, 64)
    assert sample.token == 'sample0' and sample.sample_idx == 0
    assert sample.gt_depth[0].max() == pytest.approx(5.)


def test_nuscenes_dataset_bad_infos(nus_tree, tmp_path):
    root, occ_root, infos = nus_tree
    broken = [dict(infos[0])]
    del broken[0]['lidar_token']
    mmengine.dump(broken, str(tmp_path / 'broken.pkl'))
    with pytest.raises(ValueError, match=r"broken\.pkl.*lidar_token"):
        NuScenesOccDataset(ann_file=str(tmp_path / 'broken.pkl'), data_root=root)
    mmengine.dump(dict(other=[]), str(tmp_path / 'nolist.pkl'))
    with pytest.raises(ValueError, match='nolist.pkl'):
        NuScenesOccDataset(ann_file=str(tmp_path / 'nolist.pkl'), data_root=root)


def _skipping_dataset(nus_tree, **kwargs):
    root, occ_root, _ = nus_tree
    return NuScenesOccDataset(
        ann_file='infos.pkl',
        data_root=root,
        occ_root=occ_root,
        pipeline=_pipeline('nuscenes', 6, 5),
        **kwargs)


def _truncate(path, num_bytes):
    with open(path, 'rb') as file:
        data = file.read()
    with open(path, 'wb') as file:
        file.write(data[:num_bytes])


@contextlib.contextmanager
def _warnings_logged():
    """The messages of the WARNINGs logged by the current MMLogger inside the block."""
    records = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda record: records.append(record.getMessage())
    logger = MMLogger.get_current_instance()
    logger.addHandler(handler)
    try:
        yield records
    finally:
        logger.removeHandler(handler)


def test_skip_bad_samples(nus_tree):
    root, _, _ = nus_tree
    os.remove(osp.join(root, 'samples', 'CAM_BACK', '0.jpg'))
    with pytest.raises(FileNotFoundError, match='CAM_BACK/0.jpg'):
        _skipping_dataset(nus_tree)[0]
    dataset = _skipping_dataset(nus_tree, skip_bad_samples=True)
    assert dataset[0]['data_samples'].sample_idx == 1 and dataset.num_skipped == 1
    os.remove(dataset.skip_log_path)


def test_skipped_files_are_logged_once_and_recorded(nus_tree):
    root, _, _ = nus_tree
    bad = osp.join(root, 'samples', 'CAM_BACK', '0.jpg')
    _truncate(bad, 100)
    with pytest.raises(CorruptFileError, match='CAM_BACK/0.jpg: truncated JPEG'):
        _skipping_dataset(nus_tree)[0]
    dataset = _skipping_dataset(nus_tree, skip_bad_samples=True)
    with _warnings_logged() as warnings:
        assert [dataset[i]['data_samples'].sample_idx for i in (0, 1, 0)] == [1, 1, 1]
    assert dataset.num_skipped == 2  # sample 0 twice, one file
    assert len(warnings) == 1 and 'skipped sample 0' in warnings[0] and bad in warnings[0]
    assert list(read_skip_log(dataset.skip_log_path)) == [bad]
    assert 'truncated JPEG' in read_skip_log(dataset.skip_log_path)[bad]
    os.remove(dataset.skip_log_path)


def test_skips_in_loader_workers_reach_the_end_of_epoch_report(nus_tree):
    root, _, _ = nus_tree
    bad = osp.join(root, 'samples', 'CAM_FRONT', '1.jpg')
    _truncate(bad, 0)
    dataset = _skipping_dataset(nus_tree, skip_bad_samples=True)
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=1, num_workers=2, collate_fn=pseudo_collate)
    assert sorted(batch['data_samples'][0].sample_idx for batch in loader) == [0, 0]
    assert dataset.skipped_files == {}  # the skips happened in the worker processes
    reports = []
    runner = SimpleNamespace(
        train_loop=SimpleNamespace(dataloader=loader),
        logger=SimpleNamespace(warning=reports.append))
    SkippedSamplesHook().after_train_epoch(runner)
    assert len(reports) == 1 and 'has skipped 1 file(s)' in reports[0]
    assert reports[0].endswith(f'\n  {bad}: empty image file (0 bytes)')
    os.remove(dataset.skip_log_path)


def _kitti_tree(root, frames=(0, 5), sequence='08'):
    seq = osp.join(root, 'sequences', sequence)
    for sub in ('image_2', 'velodyne', 'voxels'):
        os.makedirs(osp.join(seq, sub), exist_ok=True)
    p2 = '50 0 32 1 0 50 16 0 0 0 1 0'
    tr = '0 -1 0 0 0 0 -1 0 1 0 0 0'
    with open(osp.join(seq, 'calib.txt'), 'w') as file:
        file.write(f'P0: {p2}\nP2: {p2}\nTr: {tr}\n')
    for frame in range(frames[-1] + 1):
        cv2.imwrite(osp.join(seq, 'image_2', f'{frame:06d}.png'), np.zeros((30, 60, 3), np.uint8))
        np.array([[10., 0., 0., 1.]],
                 np.float32).tofile(osp.join(seq, 'velodyne', f'{frame:06d}.bin'))
    for frame in frames:
        raw = np.zeros(GRID, np.uint16)
        raw[1, 2, 3] = 40
        raw.tofile(osp.join(seq, 'voxels', f'{frame:06d}.label'))
        np.zeros(int(np.prod(GRID)) // 8,
                 np.uint8).tofile(osp.join(seq, 'voxels', f'{frame:06d}.invalid'))


def test_kitti_dataset_scans_labelled_frames(tmp_path):
    root = str(tmp_path / 'kitti')
    _kitti_tree(root)
    dataset = SemanticKittiOccDataset(
        split='val', data_root=root, pipeline=_pipeline('kitti', 1, 4))
    assert len(dataset) == 2
    assert [dataset.get_data_info(i)['frame_id'] for i in range(2)] == ['000000', '000005']
    info = dataset.get_data_info(0)
    np.testing.assert_allclose(info['cam2lidar'][0] @ [0., 0., 10., 1.], [10., 0., 0., 1.])
    np.testing.assert_allclose(info['lidar2img'][0] @ [10., 0., 0., 1.], [321., 160., 10., 1.])
    sample = dataset[1]['data_samples']
    assert sample.gt_occ.shape == GRID and sample.frame_id == '000005'
    assert int((sample.gt_occ == 9).sum()) == 1  # raw 40 = road = 9
    test_set = SemanticKittiOccDataset(
        split='test', sequences=['08'], data_root=root, test_mode=True)
    assert len(test_set) == 6 and test_set.get_data_info(3)['occ_path'] is None
    # --cfg-options "...sequences=['08']" arrives as [8]: the int names the 2-digit directory
    from_int = SemanticKittiOccDataset(split='test', sequences=[8], data_root=root, test_mode=True)
    assert from_int.sequences == ('08', ) and len(from_int) == 6


def test_kitti_dataset_errors(tmp_path):
    root = str(tmp_path / 'kitti')
    _kitti_tree(root)
    with pytest.raises(FileNotFoundError, match='sequences/09'):
        SemanticKittiOccDataset(split='val', sequences=['09'], data_root=root)
    os.remove(osp.join(root, 'sequences', '08', 'voxels', '000005.invalid'))
    with pytest.raises(FileNotFoundError, match='000005.invalid'):
        SemanticKittiOccDataset(split='val', data_root=root)
    with pytest.raises(ValueError, match='split'):
        SemanticKittiOccDataset(split='training', data_root=root)
    with pytest.raises(ValueError, match='non-negative int, got -1'):
        SemanticKittiOccDataset(split='val', sequences=[-1], data_root=root)
