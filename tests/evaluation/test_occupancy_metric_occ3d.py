"""OccupancyMetric(benchmark='occ3d'): the three masked mIoUs and RayIoU over a split, the
train-id conversion, the data-sample contract and its errors."""
import numpy as np
import pytest
import torch

from projects.spot_occ.datasets.class_names import OCC3D_TRAIN_CLASSES, train_ids_to_occ3d
from projects.spot_occ.evaluation import OccupancyMetric, confusion_matrix, occ3d_scores
from projects.spot_occ.evaluation.occ3d_benchmark import (OCC3D_POINT_CLOUD_RANGE, OCC3D_VOXEL_SIZE,
                                                          occ3d_table)
from projects.spot_occ.evaluation.ray_iou import ray_iou_scores, ray_iou_stats
from tests.conftest import DEVICES

SHAPE = (200, 200, 16)
EMPTY, CAR, GROUND, OTHERS = 0, 4, 11, 17  # train ids (Occ3D: 17 free, 4, 11, 0 others)
ORIGINS = np.array([[0.9858, 0.0, 1.84], [10.0, -5.0, 1.84]], dtype=np.float32)


def _sample(perfect: bool, device='cpu'):
    """Ground, a car in front (x = 8 m) and an "others" block behind (x = -16 m); the camera
    mask is the front half. The imperfect prediction calls the block behind a car: outside
    the camera mask only."""
    gt = torch.full(SHAPE, EMPTY, dtype=torch.uint8)
    gt[:, :, 2] = GROUND  # z in [-0.2, 0.2) m
    gt[120:125, 95:100, 3:5] = CAR
    gt[60:64, 100:104, 3:6] = OTHERS
    pred = gt.clone()
    gt[0, 0, 0] = 255
    if not perfect:
        pred[60:64, 100:104, 3:6] = CAR
    mask_camera = torch.zeros(SHAPE, dtype=torch.bool)
    mask_camera[100:] = True
    mask_lidar = torch.zeros(SHAPE, dtype=torch.bool)
    mask_lidar[:, :, :6] = True
    return dict(
        pred_occ=pred.to(device),
        gt_occ=gt.to(device),
        gt_mask_camera=mask_camera.to(device),
        gt_mask_lidar=mask_lidar,
        ray_origins=ORIGINS,
        sample_idx=int(perfect))


def _evaluate(samples, **options):
    metric = OccupancyMetric(benchmark='occ3d', **options)
    metric.dataset_meta = dict(classes=OCC3D_TRAIN_CLASSES)
    metric.process({}, samples)
    return metric.evaluate(size=len(samples))


@pytest.fixture(scope='module')
def results():
    return _evaluate([_sample(perfect=False), _sample(perfect=True)])


def test_camera_mask_hides_the_error_behind_the_car(results):
    # inside the camera mask the prediction is perfect: free, car and ground score 100,
    # "others" never appears there (NaN, left out)
    assert results['mIoU_camera_mask'] == pytest.approx(100.0)
    assert np.isnan(results['IoU_camera_mask_others'])
    # without the mask: others 48 TP / 96 GT (called car in one sample of two), car 100 TP /
    # (100 GT + 48 FP), ground 100
    assert results['IoU_no_mask_others'] == pytest.approx(100 * 48 / 96)
    assert results['IoU_no_mask_car'] == pytest.approx(100 * 100 / 148)
    expected = (48 / 96 + 100 / 148 + 1.0) / 3 * 100
    assert results['mIoU_no_mask'] == pytest.approx(expected)
    assert results['mIoU_lidar_mask'] == pytest.approx(expected)  # both blocks are below 2.4 m
    assert not any(key.endswith(('_free', '_empty')) for key in results)


def test_metric_equals_the_functions_over_the_split(results):
    samples = [_sample(perfect=False), _sample(perfect=True)]
    confusion = sum(
        confusion_matrix(
            train_ids_to_occ3d(s['pred_occ'].numpy()), train_ids_to_occ3d(s['gt_occ'].numpy()), 18)
        for s in samples)
    assert results['mIoU_no_mask'] == pytest.approx(100 * occ3d_scores(confusion)['miou'])
    stats = [
        ray_iou_stats(
            train_ids_to_occ3d(s['pred_occ']),
            train_ids_to_occ3d(s['gt_occ']),
            torch.from_numpy(ORIGINS).double(),
            num_classes=18,
            free_label=17,
            voxel_size=OCC3D_VOXEL_SIZE,
            pc_range=OCC3D_POINT_CLOUD_RANGE) for s in samples
    ]
    summed = {key: sum(s[key] for s in stats) for key in ('tp', 'gt', 'pred')}
    scores = ray_iou_scores(summed, free_label=17)
    for key in ('', '@1', '@2', '@4'):
        assert results[f'RayIoU{key}'] == pytest.approx(100 * scores[f'ray_iou{key}'])
    assert results['RayIoU_driveable_surface'] == pytest.approx(100.0)
    assert results['RayIoU_others'] < 100 and results['RayIoU'] < 100


@pytest.mark.parametrize('device', DEVICES)
def test_predictions_on_the_device_give_the_same_numbers(device, results):
    on_device = _evaluate([_sample(False, device), _sample(True, device)])
    assert on_device.keys() == results.keys()
    for key, value in results.items():
        assert on_device[key] == pytest.approx(value, nan_ok=True), key


def test_without_ray_iou_no_origins_are_needed():
    sample = _sample(perfect=True)
    del sample['ray_origins']
    results = _evaluate([sample], with_ray_iou=False)
    assert results['mIoU_camera_mask'] == pytest.approx(100.0)
    assert not any(key.startswith('RayIoU') for key in results)
    assert 'RayIoU: not computed' in occ3d_table(results, with_ray_iou=False)


def test_table_says_which_mask_every_number_used(results):
    table = occ3d_table(results, with_ray_iou=True)
    for text in ('IoU, camera mask', 'IoU, LiDAR mask', 'IoU, no mask', 'RayIoU, no mask',
                 'mIoU, camera mask (the official Occ3D-nuScenes mIoU): 100.00', '@4 m'):
        assert text in table
    assert table.count('\n| others ') == 1 and '| free' not in table


@pytest.mark.parametrize('key', ['gt_occ', 'gt_mask_camera', 'gt_mask_lidar', 'ray_origins'])
def test_a_missing_key_is_named(key):
    sample = _sample(perfect=True)
    del sample[key]
    metric = OccupancyMetric(benchmark='occ3d')
    with pytest.raises(KeyError, match=f"no '{key}'.*Occ3D-nuScenes dataset must give"):
        metric.process({}, [sample])


@pytest.mark.parametrize('key, value, match', [
    ('gt_mask_camera', torch.ones(SHAPE, dtype=torch.uint8), 'must be bool'),
    ('gt_mask_lidar', torch.ones(200, 200, 8, dtype=torch.bool), r'has shape \(200, 200, 8\)'),
    ('gt_occ', [0, 1], 'torch.Tensor or np.ndarray'),
    ('ray_origins', np.zeros((0, 3)), r'ray_origins must be \(K, 3\)'),
])
def test_bad_fields_are_named(key, value, match):
    sample = _sample(perfect=True)
    sample[key] = value
    with pytest.raises((ValueError, TypeError), match=match):
        OccupancyMetric(benchmark='occ3d').process({}, [sample])


def test_dataset_classes_must_be_the_train_ids():
    metric = OccupancyMetric(benchmark='occ3d')
    metric.dataset_meta = dict(classes=('free', ) + OCC3D_TRAIN_CLASSES[1:])
    with pytest.raises(ValueError, match='scores the train ids'):
        metric.process({}, [_sample(perfect=True)])


@pytest.mark.parametrize('options, match', [
    (dict(benchmark='occ3d', absent_class='zero'), r"\['absent_class'\] do not apply"),
    (dict(benchmark='occ3d', class_names=OCC3D_TRAIN_CLASSES), 'class_names'),
    (dict(benchmark='occ3d', submission_dir='x', submission_format='nuscenes'), 'submission'),
    (dict(benchmark='ssc', with_ray_iou=True), r"\['with_ray_iou'\] do not apply"),
    (dict(benchmark='kitti'), 'benchmark must be one of'),
])
def test_options_of_the_other_benchmark_are_refused(options, match):
    with pytest.raises(ValueError, match=match):
        OccupancyMetric(**options)


def test_point_cloud_range_places_the_rays_of_a_smaller_grid():
    # The scene on a half-size grid over half the range (0.4 m voxels, +-20 m), the predicted
    # car 2 voxels (0.8 m) too far: within the 1 m threshold with the right range. Read with
    # Occ3D's default range the voxels would be 0.8 m and the error 1.6 m, past it.
    sample = _sample(perfect=True)
    grids = ('pred_occ', 'gt_occ', 'gt_mask_camera', 'gt_mask_lidar')
    small = {k: v[50:150, 50:150].clone() if k in grids else v for k, v in sample.items()}
    car = small['gt_occ'] == CAR
    small['pred_occ'][car] = EMPTY
    small['pred_occ'][torch.roll(car, 2, dims=0)] = CAR
    small['ray_origins'] = ORIGINS[:1]
    right = _evaluate([small], point_cloud_range=[-20.0, -20.0, -1.0, 20.0, 20.0, 5.4])
    wrong = _evaluate([small])
    # right range: the 0.8 m shift passes the 1 m threshold about as often as the 4 m one
    assert right['RayIoU@1'] > right['RayIoU@4'] - 1.0
    # wrong range: it reads as 1.6 m and fails the 1 m threshold on the car's rays
    assert wrong['RayIoU@1'] < wrong['RayIoU@4'] - 10.0
    with pytest.raises(ValueError, match='point_cloud_range'):
        OccupancyMetric(point_cloud_range=[-20.0, -20.0, -1.0, 20.0, 20.0, 5.4])  # SSC mode
