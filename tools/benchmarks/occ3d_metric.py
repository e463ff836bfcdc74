"""Time the Occ3D-nuScenes metric on one random 200 x 200 x 16 sample.

    python tools/benchmark.py occ3d-metric [--device cpu|cuda] [--origins 8] [--repeats 5]
        [--warmup 1] [--occupied 0.05] [--json PATH]

Scopes, timed in ``--repeats`` rounds after ``--warmup`` ones, each round running every scope
once in a rotated order (median and min reported):

* ``miou``: :func:`confusion_matrix` with the camera mask + :func:`occ3d_scores` (numpy, on
  the CPU whatever ``--device``; on CUDA the grids are copied to the host first);
* ``ray_iou``: :func:`ray_iou_stats` (the 14,040 SparseOcc rays from each of ``--origins``
  origins through GT and prediction) + :func:`ray_iou_scores`, on the device;
* ``sample``: :func:`occ3d_sample_stats`, all that ``OccupancyMetric(benchmark='occ3d')``
  does per sample (three confusion matrices and the ray counts).

CPU runs at 1 torch thread always; ``--device cuda`` adds the same scopes on the GPU
(``torch.cuda.synchronize`` around each run). The sample: ground (driveable surface) in the
three lowest layers, every voxel above it occupied with probability ``--occupied`` by a random
class, free elsewhere (Occ3D is mostly free, so rays run far); the prediction is the GT with
10 % of its voxels relabelled at random; a random camera mask of 60 %; the first origin is the
nuScenes LiDAR (0.9858, 0, 1.84) m, the others random in |x|, |y| < 39 m at the same height.
The cost of RayIoU grows with the free path of the rays: a sparser scene is slower.
JSON: ``{"<device>/<scope>": {"median_ms": .., "min_ms": .., "repeats": ..}}``.
"""
import argparse
import statistics
import sys
import time
from typing import Callable, Dict

import torch

from projects.spot_occ.datasets.class_names import train_ids_to_occ3d
from projects.spot_occ.evaluation.functional import confusion_matrix, occ3d_scores
from projects.spot_occ.evaluation.occ3d_benchmark import (OCC3D_POINT_CLOUD_RANGE, OCC3D_VOXEL_SIZE,
                                                          occ3d_sample_stats)
from projects.spot_occ.evaluation.ray_iou import ray_iou_scores, ray_iou_stats

SHAPE = (200, 200, 16)
LIDAR_ORIGIN = (0.9858, 0.0, 1.84)  # metres, ego frame


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='tools/benchmark.py occ3d-metric',
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--device', choices=['cpu', 'cuda'], default='cpu')
    parser.add_argument('--origins', type=int, default=8, help='ray origins (SparseOcc: <= 8)')
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--warmup', type=int, default=1)
    parser.add_argument(
        '--occupied',
        type=float,
        default=0.05,
        help='share of the voxels above the ground that are occupied')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--json', help='write the results here')
    return parser.parse_args(argv)


def random_sample(num_origins: int, occupied: float, seed: int) -> Dict[str, torch.Tensor]:
    """Train-id GT and prediction, masks and origins of the module docstring, on the CPU."""
    gen = torch.Generator().manual_seed(seed)
    gt = torch.zeros(SHAPE, dtype=torch.uint8)  # train id 0 = empty (Occ3D free)
    objects = torch.rand(SHAPE, generator=gen) < occupied
    gt[objects] = torch.randint(1, 18, (int(objects.sum()), ), generator=gen, dtype=torch.uint8)
    gt[:, :, :3] = 11  # driveable surface
    noise = torch.rand(SHAPE, generator=gen) < 0.1
    pred = gt.clone()
    pred[noise] = torch.randint(0, 18, (int(noise.sum()), ), generator=gen, dtype=torch.uint8)
    others = (torch.rand(num_origins - 1, 3, generator=gen, dtype=torch.float64) * 78 - 39)
    others[:, 2] = LIDAR_ORIGIN[2]
    origins = torch.cat((torch.tensor([LIDAR_ORIGIN], dtype=torch.float64), others))[:num_origins]
    return dict(
        pred=pred,
        gt=gt,
        mask_camera=torch.rand(SHAPE, generator=gen) < 0.6,
        mask_lidar=torch.rand(SHAPE, generator=gen) < 0.4,
        origins=origins)


def scopes(sample: Dict[str, torch.Tensor], device: str) -> Dict[str, Callable[[], None]]:
    """The timed functions on ``device``."""
    on = {key: value.to(device) for key, value in sample.items()}
    geometry = dict(voxel_size=OCC3D_VOXEL_SIZE, pc_range=OCC3D_POINT_CLOUD_RANGE)
    pred_occ3d, gt_occ3d = train_ids_to_occ3d(on['pred']), train_ids_to_occ3d(on['gt'])

    def miou():
        pred, gt = pred_occ3d.cpu().numpy(), gt_occ3d.cpu().numpy()
        occ3d_scores(confusion_matrix(pred, gt, 18, mask=on['mask_camera'].cpu().numpy()))

    def ray_iou():
        stats = ray_iou_stats(
            pred_occ3d, gt_occ3d, on['origins'], num_classes=18, free_label=17, **geometry)
        ray_iou_scores(stats, free_label=17)

    def sample_stats():
        occ3d_sample_stats(on['pred'], on['gt'], on['mask_camera'], on['mask_lidar'],
                           sample['origins'].numpy())

    return dict(miou=miou, ray_iou=ray_iou, sample=sample_stats)


def time_interleaved(fns: Dict[str, Callable[[], None]], device: str, repeats: int,
                     warmup: int) -> Dict[str, dict]:
    """Median and min wall ms of each function over ``repeats`` rounds after ``warmup`` ones;
    every round runs each function once, in an order rotated from round to round, so a slow
    spell of a shared machine hits all of them alike."""
    names = list(fns)
    for _ in range(warmup):
        for name in names:
            fns[name]()
    times = {name: [] for name in names}
    for round_idx in range(repeats):
        shift = round_idx % len(names)
        for name in names[shift:] + names[:shift]:
            if device == 'cuda':
                torch.cuda.synchronize()
            start = time.perf_counter()
            fns[name]()
            if device == 'cuda':
                torch.cuda.synchronize()
            times[name].append((time.perf_counter() - start) * 1e3)
    return {
        name: dict(median_ms=statistics.median(t), min_ms=min(t), repeats=repeats)
        for name, t in times.items()
    }


def main(argv=None) -> Dict[str, dict]:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.device == 'cuda' and not torch.cuda.is_available():
        raise SystemExit('tools/benchmarks/occ3d_metric.py: --device cuda but CUDA is not '
                         'available')
    if args.origins < 1 or args.repeats < 1:
        raise SystemExit('tools/benchmarks/occ3d_metric.py: --origins and --repeats must be >= 1')
    torch.set_num_threads(1)
    sample = random_sample(args.origins, args.occupied, args.seed)
    free = float((sample['gt'] == 0).float().mean())
    print(f'occ3d-metric: one {SHAPE} sample ({free:.0%} free), {args.origins} origins x 14040 '
          f'rays, repeats={args.repeats} warmup={args.warmup}, CPU at 1 torch thread')
    results = {}
    for device in ['cpu'] + (['cuda'] if args.device == 'cuda' else []):
        timed = time_interleaved(scopes(sample, device), device, args.repeats, args.warmup)
        results.update({f'{device}/{scope}': res for scope, res in timed.items()})
    print(f'{"device/scope":<16}{"median ms":>12}{"min ms":>10}')
    for key, res in results.items():
        print(f'{key:<16}{res["median_ms"]:>12.1f}{res["min_ms"]:>10.1f}')
    if args.json:
        from projects.spot_occ.atomic_files import write_json
        write_json(args.json, results)
    return results


if __name__ == '__main__':
    main()
