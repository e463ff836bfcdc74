"""The registered datasets on tiny hand-made dataset trees."""
import os
import os.path as osp

import cv2
import mmengine
import numpy as np
import pytest
import torch

from projects.spot_occ.datasets import NuScenesOccDataset, SemanticKittiOccDataset
from projects.spot_occ.datasets.class_names import NUSCENES_CAMERAS
from projects.spot_occ.datasets.transforms import (BEVAugmentation, ImageAugmentation,
                                                   LoadDepthFromPoints, LoadMultiViewImages,
                                                   LoadOccupancyGT, PackOccInputs)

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


def test_skip_bad_samples(nus_tree):
    root, occ_root, _ = nus_tree
    os.remove(osp.join(root, 'samples', 'CAM_BACK', '0.jpg'))
    kwargs = dict(
        ann_file='infos.pkl',
        data_root=root,
        occ_root=occ_root,
        pipeline=_pipeline('nuscenes', 6, 5))
    with pytest.raises(FileNotFoundError, match='CAM_BACK/0.jpg'):
        NuScenesOccDataset(**kwargs)[0]
    dataset = NuScenesOccDataset(skip_bad_samples=True, **kwargs)
    assert dataset[0]['data_samples'].sample_idx == 1 and dataset.num_skipped == 1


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
