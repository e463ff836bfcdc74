"""mIoU of two trivial predictors on a config's test split, the floor a trained model must beat.

    python tools/trivial_baselines.py CONFIG [--out baselines.json]

- ``all_empty``: every voxel predicted empty (class 0).
- ``majority``: every voxel predicted as its most frequent valid class over the training split
  (per voxel position; ties go to the lower class id).

GT is read through the config's own datasets and the occupancy-loading step of their pipelines,
so it is exactly what ``tools/test.py`` scores.
"""
import argparse

import numpy as np
from _launch import REPO_ROOT  # noqa: F401  (puts the repo root on sys.path)


def gt_grids(dataset_cfg):
    """Yield the uint8 GT grids of a dataset config, loaded by its LoadOccupancyGT step."""
    from mmdet3d.registry import DATASETS
    steps = [step for step in dataset_cfg['pipeline'] if step['type'] == 'LoadOccupancyGT']
    if not steps:
        raise ValueError('the dataset pipeline has no LoadOccupancyGT step')
    dataset = DATASETS.build(dict(dataset_cfg, pipeline=steps, test_mode=True))
    for index in range(len(dataset)):
        yield np.asarray(dataset[index]['gt_occ'], dtype=np.uint8)


def majority_grid(grids, num_classes: int, ignore_index: int = 255) -> np.ndarray:
    """(X, Y, Z) per-voxel most frequent valid class over ``grids`` (0 where never valid)."""
    counts = None
    for grid in grids:
        if counts is None:
            counts = np.zeros(grid.shape + (num_classes, ), np.int32)  # (X, Y, Z, C)
        valid = grid != ignore_index
        np.add.at(counts, (*np.nonzero(valid), grid[valid]), 1)
    if counts is None:
        raise ValueError('the training split is empty')
    return counts.argmax(axis=-1).astype(np.uint8)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('config')
    parser.add_argument('--out', help='write {baseline: scores} as JSON')
    args = parser.parse_args(argv)

    from mmengine.config import Config
    from mmengine.registry import init_default_scope

    import projects.spot_occ  # noqa: F401  (registers the datasets and transforms)
    from projects.spot_occ.evaluation.functional import confusion_matrix, ssc_scores

    cfg = Config.fromfile(args.config)
    init_default_scope(cfg.get('default_scope', 'mmdet3d'))
    num_classes = cfg.num_classes
    majority = majority_grid(gt_grids(cfg.train_dataloader.dataset), num_classes)
    confusion = dict(all_empty=0, majority=0)
    for gt in gt_grids(cfg.test_dataloader.dataset):
        confusion['all_empty'] = confusion['all_empty'] + confusion_matrix(
            np.zeros_like(gt), gt, num_classes)
        confusion['majority'] = confusion['majority'] + confusion_matrix(majority, gt, num_classes)
    results = {}
    for name, matrix in confusion.items():
        scores = ssc_scores(matrix)
        results[name] = dict(SC_IoU=100 * scores['iou'], SSC_mIoU=100 * scores['miou'])
        print(f'{name:10s} SC IoU {results[name]["SC_IoU"]:6.2f}  '
              f'SSC mIoU {results[name]["SSC_mIoU"]:6.2f}')
    if args.out:
        from projects.spot_occ.datasets.io import write_json
        write_json(args.out, results)
    return results


if __name__ == '__main__':
    main()
