"""Scores of two trivial predictors on a config's test split, the floor a trained model must beat.

    python tools/trivial_baselines.py CONFIG [--out baselines.json] [--cfg-options k=v ...]

- ``majority``: every voxel predicted as its most frequent valid class over the training split
  (per voxel position; ties go to the lower class id).
- ``all_empty``: every voxel predicted empty (class 0).

For Occ3D configs the GT step also gives each sample its camera and LiDAR masks and its ray
origins, so the predictors get the Occ3D scores (camera-mask mIoU, RayIoU) like the model.

GT is read through the config's own datasets and the occupancy-loading step of their pipelines,
so it is exactly what ``tools/test.py`` scores, and each predictor is scored by the config's own
``test_evaluator`` (an ``OccupancyMetric``, its ``absent_class`` rule included; any submission
output switched off). So ``--out`` holds, per predictor, the keys and numbers of the
``metrics.json`` that ``tools/test.py --out`` writes: ``SC_IoU``, ``SC_Precision``,
``SC_Recall``, ``SSC_mIoU`` and ``IoU_<class>`` (percent).
"""
import argparse
from typing import Dict

import numpy as np
from _launch import load_config  # (also puts the repo root on sys.path)
from mmengine.config import DictAction

from projects.spot_occ.datasets.class_statistics import gt_dataset, gt_grids, majority_grid

METRIC_TYPES = ('OccupancyMetric', 'mmdet3d.OccupancyMetric')

# what a GT step gives the metric besides gt_occ: Occ3D's masks and RayIoU's origins
SAMPLE_KEYS = ('gt_mask_camera', 'gt_mask_lidar', 'ray_origins')
HEADLINE_KEYS = ('SC_IoU', 'SSC_mIoU', 'mIoU_camera_mask', 'RayIoU')


def metric_sample(results: dict) -> dict:
    """The GT-step output of one test sample as the metric reads a data sample: ``gt_occ``
    ((X, Y, Z) uint8) plus the Occ3D masks (bool) and ``ray_origins`` where the step gives them."""
    sample = dict(gt_occ=np.asarray(results['gt_occ'], dtype=np.uint8))
    for key in SAMPLE_KEYS:
        if key in results:
            value = np.asarray(results[key])
            sample[key] = value.astype(bool) if key.startswith('gt_mask') else value
    return sample


def occupancy_metric_cfg(evaluator_cfg, config_path: str) -> dict:
    """The one OccupancyMetric of a ``test_evaluator`` (a dict or a list), scoring only."""
    evaluators = evaluator_cfg if isinstance(evaluator_cfg, (list, tuple)) else [evaluator_cfg]
    found = [dict(e) for e in evaluators if e.get('type') in METRIC_TYPES]
    if len(found) != 1:
        raise ValueError(f'{config_path}: test_evaluator needs exactly one OccupancyMetric, got '
                         f'{[e.get("type") for e in evaluators]}')
    return dict(found[0], submission_dir=None, submission_format=None, format_only=False)


def build_metric(metric_cfg: dict, dataset_meta: dict):
    """An OccupancyMetric from ``metric_cfg`` (``occupancy_metric_cfg``), its class names
    defaulting to ``dataset_meta``'s (the test dataset's metainfo), as in a test loop."""
    from mmdet3d.registry import METRICS
    metric = METRICS.build(metric_cfg)
    metric.dataset_meta = dataset_meta
    return metric


def metric_scores(metric) -> Dict[str, float]:
    """The metric's output over the samples it processed, as ``tools/test.py --out`` writes it."""
    return {key: float(value) for key, value in metric.evaluate(len(metric.results)).items()}


def main(argv=None) -> Dict[str, Dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('config')
    parser.add_argument('--out', help='write {predictor: metrics} as JSON')
    parser.add_argument('--cfg-options', nargs='+', action=DictAction, default={})
    args = parser.parse_args(argv)

    cfg = load_config(args.config, args.cfg_options)
    metric_cfg = occupancy_metric_cfg(cfg.test_evaluator, args.config)
    majority = majority_grid(gt_grids(cfg.train_dataloader.dataset), cfg.num_classes)
    test_set = gt_dataset(cfg.test_dataloader.dataset)
    predictors = dict(majority=lambda gt: majority, all_empty=np.zeros_like)
    metrics = {name: build_metric(metric_cfg, test_set.metainfo) for name in predictors}
    for index in range(len(test_set)):
        sample = metric_sample(test_set[index])
        for name, predict in predictors.items():
            metrics[name].process({}, [dict(sample, pred_occ=predict(sample['gt_occ']))])
    results = {}
    for name, metric in metrics.items():
        print(f'{name}:')  # the metric logs its table
        results[name] = metric_scores(metric)
    for name, scores in results.items():
        print(f'{name:10s} ' + '  '.join(f'{key} {scores[key]:6.2f}'
                                         for key in HEADLINE_KEYS if key in scores))
    if args.out:
        from projects.spot_occ.atomic_files import write_json
        write_json(args.out, results)
    return results


if __name__ == '__main__':
    main()
