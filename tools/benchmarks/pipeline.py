"""Time every step of a config's training data pipeline, per sample.

    python tools/benchmark.py pipeline CONFIG [--samples 20] [--split train|test] [--json PATH]
        [--cfg-options key=value ...]

Runs the first ``--samples`` samples of the split's dataset (evenly spread over it) through the
pipeline one step at a time and reports, per step, the median and the max wall time per sample,
and the median of the whole pipeline. With ``num_workers=0`` (the CPU demo configs) this is the
``data_time`` the training log shows, per sample. Augmentation draws from numpy's global
generator, seeded with 0 first.
JSON: ``{"<step type>": {"median_ms": .., "max_ms": ..}, "total": {...}, "samples": N}``.
"""
import argparse
import copy
import statistics
import time
from collections import defaultdict

import numpy as np
from mmengine.config import DictAction


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='tools/benchmark.py pipeline',
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('config')
    parser.add_argument('--samples', type=int, default=20)
    parser.add_argument('--split', choices=['train', 'test'], default='train')
    parser.add_argument('--json', help='write the results here')
    parser.add_argument('--cfg-options', nargs='+', action=DictAction, default={})
    return parser.parse_args(argv)


def main(argv=None) -> dict:
    from _launch import load_config
    from mmdet3d.registry import DATASETS, TRANSFORMS
    args = parse_args(argv)
    cfg = load_config(args.config, args.cfg_options)
    dataset_cfg = copy.deepcopy(cfg[f'{args.split}_dataloader'].dataset)
    steps = dataset_cfg.pipeline
    dataset_cfg.pipeline = []  # the raw sample info; the steps run one by one below
    dataset = DATASETS.build(dataset_cfg)
    transforms = [TRANSFORMS.build(step) for step in steps]
    names = [f'{i}:{step["type"]}' for i, step in enumerate(steps)]
    np.random.seed(0)
    times = defaultdict(list)
    indices = np.linspace(0, len(dataset) - 1, min(args.samples, len(dataset))).astype(int)
    for index in indices:
        results = dataset[int(index)]
        total = 0.0
        for name, transform in zip(names, transforms):
            start = time.perf_counter()
            results = transform(results)
            elapsed = time.perf_counter() - start
            times[name].append(elapsed)
            total += elapsed
        times['total'].append(total)
    summary = {
        name: dict(median_ms=1e3 * statistics.median(values), max_ms=1e3 * max(values))
        for name, values in times.items()
    }
    print(f'{args.config}: {args.split} pipeline, {len(indices)} samples, ms per sample')
    print(f'{"step":<32} {"median":>8} {"max":>8}')
    for name, row in summary.items():
        print(f'{name:<32} {row["median_ms"]:8.1f} {row["max_ms"]:8.1f}')
    summary['samples'] = len(indices)
    if args.json:
        from projects.spot_occ.atomic_files import write_json
        write_json(args.json, summary)
    return summary
