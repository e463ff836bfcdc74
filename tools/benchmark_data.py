"""Time the nuScenes-sized data pipeline on synthetic files (not a test).

One sample: 6 JPEG images 900x1600 -> 256x704 (train augmentation), a 512x512x40 GT from an
.npy of ~300k rows, depth maps from 35k LiDAR points. Prints the median of ``--repeats``
runs per stage and in total.

    python tools/benchmark_data.py [--repeats 5] [--rows 300000]
"""
import argparse
import os.path as osp
import sys
import tempfile
import time

import cv2
import numpy as np

REPO_ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))
if REPO_ROOT not in sys.path:  # `python tools/x.py` puts tools/, not the repo root, on the path
    sys.path.insert(0, REPO_ROOT)

# isort: off
from projects.spot_occ.datasets.nuscenes_occ_dataset import camera_matrices  # noqa: E402
from projects.spot_occ.datasets.transforms import (  # noqa: E402
    ImageAugmentation, LoadDepthFromPoints, LoadMultiViewImages, LoadOccupancyGT, PackOccInputs)
# isort: on


def make_sample(root: str, num_rows: int, rng: np.random.RandomState) -> dict:
    """Write the synthetic files and return the pipeline's input dict."""
    yy, xx = np.mgrid[0:900, 0:1600]
    paths, matrices = [], []
    for cam in range(6):
        image = np.stack([(xx * 0.15 + cam * 20) % 255, (yy * 0.25) % 255, (xx + yy) * 0.08 % 255],
                         axis=2)
        image = (image + rng.normal(0, 12, image.shape)).clip(0, 255).astype(np.uint8)
        paths.append(osp.join(root, f'cam{cam}.jpg'))
        cv2.imwrite(paths[-1], image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        yaw = np.deg2rad(60 * cam)
        forward = np.array([np.cos(yaw), np.sin(yaw), 0.])
        right = np.array([np.sin(yaw), -np.cos(yaw), 0.])
        rotation = np.stack([right, [0., 0., -1.], forward], axis=1)  # cam axes in lidar
        matrices.append(
            camera_matrices(
                np.array([[1260., 0, 800], [0, 1260., 450], [0, 0, 1]]), rotation, np.zeros(3)))
    voxels = rng.choice(512 * 512 * 40, num_rows, replace=False)
    x, y, z = np.unravel_index(voxels, (512, 512, 40))
    rows = np.stack([z, y, x, rng.randint(0, 17, num_rows)], axis=1).astype(np.int64)
    rows[:num_rows // 100, :3] = rows[num_rows // 100:2 * (num_rows // 100), :3]  # 1% dups
    np.save(osp.join(root, 'occ.npy'), rows)
    points = np.concatenate([
        rng.uniform(-50, 50, (35000, 2)),
        rng.uniform(-3, 3, (35000, 1)),
        rng.uniform(0, 1, (35000, 2))
    ],
                            axis=1).astype(np.float32)
    points.tofile(osp.join(root, 'points.bin'))
    stacked = {
        key: np.stack([m[key] for m in matrices]).astype(np.float32)
        for key in ('cam2img', 'cam2lidar', 'lidar2img')
    }
    return dict(
        img_paths=paths,
        occ_path=osp.join(root, 'occ.npy'),
        sample_idx=0,
        lidar_path=osp.join(root, 'points.bin'),
        bda_matrix=np.eye(4, dtype=np.float32),
        **stacked)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--rows', type=int, default=300000)
    args = parser.parse_args()
    stages = [('load images', LoadMultiViewImages(num_cameras=6)),
              ('augment images', ImageAugmentation(final_size=(256, 704), is_train=True)),
              ('load GT', LoadOccupancyGT(dataset='nuscenes')),
              ('depth maps', LoadDepthFromPoints(num_features=5, min_depth=2., max_depth=58.)),
              ('pack', PackOccInputs())]
    with tempfile.TemporaryDirectory() as root:
        sample = make_sample(root, args.rows, np.random.RandomState(0))
        times = np.zeros((args.repeats, len(stages)))
        for run in range(args.repeats):
            results = dict(sample)
            for index, (_, stage) in enumerate(stages):
                start = time.perf_counter()
                results = stage(results)
                times[run, index] = time.perf_counter() - start
    print(f'median of {args.repeats} runs (ms), {args.rows} GT rows, {cv2.getNumThreads()} '
          f'OpenCV threads:')
    for (name, _), column in zip(stages, times.T):
        print(f'  {name:15s} {1000 * np.median(column):8.1f}')
    print(f'  {"total":15s} {1000 * np.median(times.sum(axis=1)):8.1f}')


if __name__ == '__main__':
    main()
