"""tools/create_data.py on tiny hand-made nuScenes json tables and KITTI trees."""
import json
import os
import os.path as osp

import mmengine
import numpy as np
import pytest

from projects.spot_occ.datasets import (NuScenesOccDataset, Occ3DNuScenesDataset,
                                        SemanticKittiOccDataset, write_occ3d_labels)
from projects.spot_occ.datasets.class_names import NUSCENES_CAMERAS
from projects.spot_occ.datasets.converters.nuscenes_occ_converter import (quaternion_to_matrix,
                                                                          relative_to_root)
from tests.datasets.test_datasets import _kitti_tree
from tools.create_data import main

QUAT_Z90 = [np.cos(np.pi / 4), 0., 0., np.sin(np.pi / 4)]  # [w, x, y, z]


def test_quaternion_to_matrix():
    np.testing.assert_allclose(
        quaternion_to_matrix(QUAT_Z90), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def _tables(root, version, num_samples=2):
    channels = ('LIDAR_TOP', ) + NUSCENES_CAMERAS
    sensors = [
        dict(token=f's_{ch}', channel=ch, modality='lidar' if ch == 'LIDAR_TOP' else 'camera')
        for ch in channels
    ]
    calibs = [
        dict(
            token=f'c_{ch}',
            sensor_token=f's_{ch}',
            translation=[0., 0., 1.8],
            rotation=[1., 0., 0., 0.],
            camera_intrinsic=[]) for ch in channels[:1]
    ]
    calibs += [
        dict(
            token=f'c_{ch}',
            sensor_token=f's_{ch}',
            translation=[1., 2., 1.5],
            rotation=QUAT_Z90,
            camera_intrinsic=[[100, 0, 50], [0, 100, 40], [0, 0, 1]]) for ch in channels[1:]
    ]
    samples, sample_data, poses = [], [], []
    for index in range(num_samples):
        samples.append(
            dict(token=f'sample{index}', timestamp=index, scene_token='scene0', prev='', next=''))
        for ch in channels:
            token = f'sd_{index}_{ch}'
            # camera ego pose is 1 m ahead of the lidar's (different timestamps)
            poses.append(
                dict(
                    token=f'pose_{token}',
                    timestamp=index,
                    rotation=[1., 0, 0, 0],
                    translation=[0. if ch == 'LIDAR_TOP' else 1., 0., 0.]))
            sample_data.append(
                dict(
                    token=token,
                    sample_token=f'sample{index}',
                    ego_pose_token=f'pose_{token}',
                    calibrated_sensor_token=f'c_{ch}',
                    timestamp=index,
                    is_key_frame=True,
                    filename=f'samples/{ch}/{index}.x'))
        sample_data.append(
            dict(
                token=f'sweep{index}',
                sample_token=f'sample{index}',
                ego_pose_token='x',
                calibrated_sensor_token='c_LIDAR_TOP',
                timestamp=index,
                is_key_frame=False,
                filename='sweeps/x'))
    tables = dict(
        sample=samples,
        sample_data=sample_data,
        calibrated_sensor=calibs,
        sensor=sensors,
        ego_pose=poses,
        scene=[dict(token='scene0', name='scene-0001')])
    os.makedirs(osp.join(root, version))
    for name, rows in tables.items():
        with open(osp.join(root, version, f'{name}.json'), 'w') as file:
            json.dump(rows, file)


def test_nuscenes_from_json_tables(tmp_path):
    root, occ, out = str(tmp_path / 'nus'), str(tmp_path / 'occ'), str(tmp_path / 'out')
    _tables(root, 'v1.0-mini')
    occ_dir = osp.join(occ, 'scene_scene0', 'occupancy')
    os.makedirs(occ_dir)
    np.save(osp.join(occ_dir, 'sd_1_LIDAR_TOP.npy'), np.zeros((0, 4)))  # only sample1 labelled
    split_file = str(tmp_path / 'splits.json')
    with open(split_file, 'w') as file:
        json.dump(dict(train=['scene-0001'], val=[]), file)
    main([
        'nuscenes-occ', '--root-path', root, '--occ-path', occ, '--out-dir', out, '--version',
        'v1.0-mini', '--split-file', split_file
    ])
    train = mmengine.load(osp.join(out, 'nuscenes_occ_infos_train.pkl'))
    assert len(mmengine.load(osp.join(out, 'nuscenes_occ_infos_val.pkl'))['infos']) == 0
    (info, ) = train['infos']
    assert info['token'] == 'sample1' and info['lidar_token'] == 'sd_1_LIDAR_TOP'
    assert info['lidar_path'] == 'samples/LIDAR_TOP/1.x'
    cam = info['cams']['CAM_BACK']
    np.testing.assert_allclose(cam['sensor2lidar_rotation'], quaternion_to_matrix(QUAT_Z90))
    # cam in lidar = cam ego offset (1, 0, 0) + cam mount (1, 2, 1.5) - lidar mount (0, 0, 1.8)
    np.testing.assert_allclose(cam['sensor2lidar_translation'], [2., 2., -0.3], atol=1e-12)
    dataset = NuScenesOccDataset(
        ann_file=osp.join(out, 'nuscenes_occ_infos_train.pkl'), data_root=root, occ_root=occ)
    assert dataset.get_data_info(0)['img_paths'][0] == osp.join(root, 'samples/CAM_FRONT/1.x')
    main([
        'nuscenes-occ', '--root-path', root, '--occ-path', occ, '--out-dir', out, '--version',
        'v1.0-mini'
    ])
    assert len(mmengine.load(osp.join(out, 'nuscenes_occ_infos_v1.0-mini.pkl'))['infos']) == 1


def _openocc_info(index):
    cams = {
        cam:
        dict(
            data_path=f'./data/nuscenes/samples/{cam}/{index}.jpg',
            cam_intrinsic=np.eye(3),
            sensor2lidar_rotation=np.eye(3),
            sensor2lidar_translation=np.zeros(3))
        for cam in NUSCENES_CAMERAS
    }
    return dict(
        token=f't{index}',
        lidar_path=f'./data/nuscenes/samples/LIDAR_TOP/{index}.bin',
        lidar_token=f'l{index}',
        scene_token='s',
        cams=cams)


def test_nuscenes_from_openoccupancy(tmp_path):
    occ = str(tmp_path / 'occ')
    os.makedirs(osp.join(occ, 'scene_s', 'occupancy'))
    np.save(osp.join(occ, 'scene_s', 'occupancy', 'l0.npy'), np.zeros((0, 4)))
    pkl = str(tmp_path / 'nuscenes_occ_infos_val.pkl')
    mmengine.dump(
        dict(infos=[_openocc_info(0), _openocc_info(1)], metadata=dict(version='v1.0-trainval')),
        pkl)
    out = str(tmp_path / 'out')
    main(['nuscenes-occ', '--occ-path', occ, '--out-dir', out, '--from-openoccupancy', pkl])
    converted = mmengine.load(osp.join(out, 'nuscenes_occ_infos_val.pkl'))
    (info, ) = converted['infos']
    assert info['lidar_path'] == 'samples/LIDAR_TOP/0.bin'
    assert info['cams']['CAM_FRONT']['data_path'] == 'samples/CAM_FRONT/0.jpg'
    assert converted['metainfo']['version'] == 'v1.0-trainval'
    bad = _openocc_info(0)
    del bad['cams']['CAM_BACK']['cam_intrinsic']
    mmengine.dump(dict(infos=[bad]), pkl)
    with pytest.raises(ValueError, match='CAM_BACK.*cam_intrinsic'):
        main(['nuscenes-occ', '--occ-path', occ, '--out-dir', out, '--from-openoccupancy', pkl])
    with pytest.raises(ValueError, match='overwrite'):
        main([
            'nuscenes-occ', '--occ-path', occ, '--out-dir',
            str(tmp_path), '--from-openoccupancy', pkl
        ])
    with pytest.raises(ValueError, match='samples/'):
        relative_to_root('/data/other/x.jpg')


def test_semantickitti_infos(tmp_path):
    root, out = str(tmp_path / 'kitti'), str(tmp_path / 'out')
    _kitti_tree(root)
    main(['semantickitti', '--root-path', root, '--out-dir', out, '--splits', 'val'])
    path = osp.join(out, 'semantickitti_infos_val.pkl')
    assert len(mmengine.load(path)['data_list']) == 2
    dataset = SemanticKittiOccDataset(split='val', data_root=root, ann_file=path)
    scanned = SemanticKittiOccDataset(split='val', data_root=root)
    for i in range(2):
        assert dataset.get_data_info(i)['occ_path'] == scanned.get_data_info(i)['occ_path']
        np.testing.assert_array_equal(
            dataset.get_data_info(i)['lidar2img'],
            scanned.get_data_info(i)['lidar2img'])
    with pytest.raises(FileNotFoundError, match='sequences/11'):
        main(['semantickitti', '--root-path', root, '--out-dir', out, '--splits', 'test'])


def _edit_table(root, version, name, edit):
    path = osp.join(root, version, f'{name}.json')
    with open(path) as file:
        rows = json.load(file)
    for row in rows:
        edit(row)
    with open(path, 'w') as file:
        json.dump(rows, file)


def test_occ3d_from_json_tables(tmp_path, capsys):
    root, gts, out = str(tmp_path / 'nus'), str(tmp_path / 'gts'), str(tmp_path / 'out')
    _tables(root, 'v1.0-mini', num_samples=3)

    def drive(row):  # the second key frame's ego stands 30 m on, facing +y
        if row['token'] == 'pose_sd_1_LIDAR_TOP':
            row.update(translation=[30., 0., 0.], rotation=QUAT_Z90)

    _edit_table(root, 'v1.0-mini', 'ego_pose', drive)
    samples_json = osp.join(root, 'v1.0-mini', 'sample.json')
    with open(samples_json) as file:
        samples = json.load(file)
    with open(samples_json, 'w') as file:  # out of time order: the converter sorts
        json.dump(samples[::-1], file)
    grid = np.full((4, 4, 2), 17, np.uint8)
    for token in ('sample0', 'sample1'):  # sample2 has no labels
        write_occ3d_labels(
            osp.join(gts, 'scene-0001', token, 'labels.npz'), grid, grid < 17, grid == 17)
    split_file = str(tmp_path / 'splits.json')
    with open(split_file, 'w') as file:
        json.dump(dict(train=['scene-0001'], val=[]), file)
    main([
        'occ3d', '--root-path', root, '--occ-path', gts, '--out-dir', out, '--version', 'v1.0-mini',
        '--split-file', split_file
    ])
    assert 'dropped 1 samples without an Occ3D labels.npz' in capsys.readouterr().out
    train = mmengine.load(osp.join(out, 'occ_infos_temporal_train.pkl'))
    assert len(mmengine.load(osp.join(out, 'occ_infos_temporal_val.pkl'))['infos']) == 0
    assert train['metainfo'] == dict(version='v1.0-mini', dataset='occ3d-nuscenes', split='train')
    first, second = train['infos']
    assert [first['token'], second['token']] == ['sample0', 'sample1']
    assert [first['frame_idx'], second['frame_idx']] == [0, 1]
    assert first['occ_gt_path'] == 'gts/scene-0001/sample0/labels.npz'
    assert first['scene_name'] == 'scene-0001' and 'prev' in first and 'next' in first
    assert first['lidar2ego_translation'] == [0., 0., 1.8]
    assert second['ego2global_translation'] == [30., 0., 0.]
    dataset = Occ3DNuScenesDataset(
        ann_file=osp.join(out, 'occ_infos_temporal_train.pkl'), data_root=root, occ_root=gts)
    info = dataset.get_data_info(0)
    assert info['occ_path'] == osp.join(gts, 'scene-0001', 'sample0', 'labels.npz')
    assert info['img_paths'][0] == osp.join(root, 'samples/CAM_FRONT/0.x')
    # CAM_BACK in the ego frame: its mount (1, 2, 1.5) plus its ego's 1 m lead over the lidar's
    np.testing.assert_allclose(info['cam2lidar'][3][:3, 3], [2., 2., 1.5], atol=1e-6)
    # each key frame's LiDAR seen from the other: 30 m on along x; the second ego faces global
    # +y, so the first LiDAR (30 m along global -x) is on its left, at +y
    np.testing.assert_allclose(info['ray_origins'], [[0., 0., 1.8], [30., 0., 1.8]], atol=1e-5)
    np.testing.assert_allclose(
        dataset.get_data_info(1)['ray_origins'], [[0., 30., 1.8], [0., 0., 1.8]], atol=1e-5)
    main([
        'occ3d', '--root-path', root, '--occ-path', gts, '--out-dir', out, '--version', 'v1.0-mini'
    ])
    assert len(mmengine.load(osp.join(out, 'occ_infos_temporal_v1.0-mini.pkl'))['infos']) == 2
