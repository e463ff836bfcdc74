"""Generate the synthetic demo datasets in the nuScenes-Occupancy and SemanticKITTI layouts.

    python tools/make_demo_data.py --out data/demo --num-train 8 --num-val 2 --seed 0 \
        [--grid 128 128 16] [--img-size H W] [--nuscenes-range-scale S] \
        [--kitti-range-scale S] [--building-shell M] [--format nuscenes|kitti|both]

Writes ``{out}/nuscenes`` (data root; occupancy under ``{out}/nuscenes/nuScenes-Occupancy``,
infos ``nuscenes_occ_infos_{train,val}.pkl``) and ``{out}/kitti`` (train frames in sequence
00, held-out frames in sequence 08), each with a ``synthetic_meta.json`` (grid, range, image
size, class histogram). ``--{nuscenes,kitti}-range-scale`` shrink (or grow) the x / y range of
that dataset's profile about the LiDAR (nuScenes 0.5: +-25.6 m); ``--building-shell`` sets
the wall and roof thickness of the hollow buildings (default 0.5 m). Scenes are deterministic in
(seed, index); validation scenes use the indices after the training ones, so they never
repeat a training scene.
"""
import argparse
import json
import os.path as osp
import sys
import time

import numpy as np

REPO_ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))
if REPO_ROOT not in sys.path:
    sys.path.insert(0, REPO_ROOT)

from projects.spot_occ.datasets.synthetic import writers  # noqa: E402
from projects.spot_occ.datasets.synthetic import generate_scene, get_profile  # noqa: E402

KITTI_SEQUENCES = dict(train='00', val='08')
BASE_TIMESTAMP = 1_600_000_000_000_000


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description='Generate synthetic occupancy demo data')
    parser.add_argument('--out', default='data/demo', help='output root')
    parser.add_argument('--num-train', type=int, default=8, help='training scenes')
    parser.add_argument('--num-val', type=int, default=2, help='held-out scenes')
    parser.add_argument('--seed', type=int, default=0, help='base seed')
    parser.add_argument(
        '--grid',
        type=int,
        nargs=3,
        metavar=('X', 'Y', 'Z'),
        help='occupancy grid (default: 128 128 16 for both datasets)')
    parser.add_argument(
        '--img-size',
        type=int,
        nargs=2,
        metavar=('H', 'W'),
        help='image size (default: nuScenes 128 352, KITTI 128 416)')
    for dataset in ('nuscenes', 'kitti'):
        parser.add_argument(
            f'--{dataset}-range-scale',
            type=float,
            default=1.0,
            help=f'scale of the {dataset} x / y range (default 1)')
    parser.add_argument(
        '--building-shell',
        type=float,
        default=0.5,
        help='wall / roof thickness of the buildings in m (default 0.5)')
    parser.add_argument('--azimuth', type=int, default=1024, help='LiDAR azimuth steps')
    parser.add_argument('--format', choices=('nuscenes', 'kitti', 'both'), default='both')
    args = parser.parse_args(argv)
    if args.num_train < 0 or args.num_val < 0 or args.num_train + args.num_val == 0:
        parser.error('--num-train and --num-val must be >= 0 and not both 0')
    return args


def format_histogram(counts: np.ndarray, class_names) -> str:
    """One line per class: id, name, voxel count, percentage (255 = ignored last)."""
    total = counts.sum()
    rows = [(i, name, counts[i]) for i, name in enumerate(class_names)]
    rows.append((255, 'ignored', counts[255]))
    return '\n'.join(f'  {i:3d} {name:22s} {n:10d} {100.0 * n / total:8.3f}%'
                     for i, name, n in rows)


def make_dataset(dataset: str, args) -> None:
    """Generate, write and summarise all scenes of one dataset format."""
    profile = get_profile(dataset)
    root = osp.join(args.out, dataset)
    counts = np.zeros(256, np.int64)
    infos = dict(train=[], val=[])
    seconds = []
    grid = img_size = None
    splits = ['train'] * args.num_train + ['val'] * args.num_val
    for index, split in enumerate(splits):
        start = time.perf_counter()
        scene = generate_scene(
            args.seed,
            index,
            dataset,
            args.grid,
            args.img_size,
            num_azimuth=args.azimuth,
            range_scale=getattr(args, f'{dataset}_range_scale'),
            building_shell=args.building_shell)
        generated = time.perf_counter()
        if dataset == 'nuscenes':
            timestamp = BASE_TIMESTAMP + (args.seed * 100_000 + index) * 500_000
            infos[split].append(writers.write_nuscenes_scene(scene, root, timestamp))
        else:
            frame_id = f'{len(infos[split]):06d}'
            writers.write_kitti_scene(scene, root, KITTI_SEQUENCES[split], frame_id)
            infos[split].append(frame_id)
        seconds.append((generated - start, time.perf_counter() - generated))
        counts += np.bincount(scene.labels.reshape(-1), minlength=256)
        grid, img_size = scene.grid, scene.cameras[0].img_size
        print(f'[{dataset}] scene {index} ({split}): generate {seconds[-1][0]:.2f}s, '
              f'write {seconds[-1][1]:.2f}s')
    metadata = dict(
        grid_size=list(grid.shape),
        point_cloud_range=list(grid.point_cloud_range),
        img_size=list(img_size),
        seed=args.seed,
        class_names=list(profile.class_names))
    if dataset == 'nuscenes':
        for split, split_infos in infos.items():
            if split_infos:
                writers.write_nuscenes_infos(
                    osp.join(root, writers.NUSCENES_INFO_NAME.format(split=split)), split_infos,
                    metadata)
    with open(osp.join(root, 'synthetic_meta.json'), 'w') as file:
        json.dump(
            dict(
                metadata,
                num_scenes={
                    k: len(v)
                    for k, v in infos.items()
                },
                class_histogram={
                    name: int(counts[i])
                    for i, name in enumerate(profile.class_names)
                },
                ignored=int(counts[255])),
            file,
            indent=2)
    mean = np.mean(seconds, axis=0)
    print(f'[{dataset}] {len(splits)} scenes at grid {grid.shape}, images {img_size}: '
          f'{mean[0]:.2f}s generate + {mean[1]:.2f}s write per scene -> {root}')
    print(f'[{dataset}] class histogram over all scenes:\n' +
          format_histogram(counts, profile.class_names))


def main(argv=None):
    args = parse_args(argv)
    start = time.perf_counter()
    for dataset in (('nuscenes', 'kitti') if args.format == 'both' else (args.format, )):
        make_dataset(dataset, args)
    print(f'done in {time.perf_counter() - start:.1f}s')


if __name__ == '__main__':
    main()
