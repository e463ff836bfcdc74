"""Time and peak memory of each stage of the model front on one nuScenes-sized sample.

    python tools/benchmarks/model_front.py [--config configs/spot_occ_nusc.py] [--repeats 3]
        [--device cpu|cuda] [--threads N] [--json PATH]

Stages (forward, no grad, batch 1, 6 cameras at the config's image size, real nuScenes
calibration): image backbone + neck, LSS depth net, LSS frustum geometry, LSS lift-splat
(``lss_functional.lift_splat``, the model's lift and voxel pooling in one), sparse encoder,
sparse feature pyramid. Times are medians over
``--repeats`` after one warm-up; memory is the peak over the stage minus the memory before it
(CPU: resident set size sampled every 2 ms; CUDA: ``max_memory_allocated``).
"""
import argparse
import os.path as osp
import statistics
import sys
import threading
import time
from contextlib import contextmanager

REPO_ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
if REPO_ROOT not in sys.path:
    sys.path.insert(0, REPO_ROOT)

import numpy as np  # noqa: E402
import torch  # noqa: E402
from mmengine.config import Config  # noqa: E402

# real nuScenes calibration (MMDetection3D's test fixture, stored with the tests)
NUS_INFO = osp.join(REPO_ROOT, 'tests', 'data', 'real_samples', 'nuscenes', 'nus_info.pkl')


def rss_bytes() -> int:
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * 4096


class PeakMemory:
    """Peak memory of a block: CPU RSS sampled by a thread, or CUDA max_memory_allocated."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.peak = 0

    @contextmanager
    def measure(self):
        if self.device.type == 'cuda':
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
            start = torch.cuda.memory_allocated()
            yield
            torch.cuda.synchronize()
            self.peak = torch.cuda.max_memory_allocated() - start
            return
        start, stop = rss_bytes(), threading.Event()
        samples = [start]

        def sample():
            while not stop.is_set():
                samples.append(rss_bytes())
                time.sleep(0.002)

        thread = threading.Thread(target=sample, daemon=True)
        thread.start()
        yield
        stop.set()
        thread.join()
        samples.append(rss_bytes())
        self.peak = max(samples) - start


def nuscenes_cameras(image_size, device):
    """Real calibration of the first nuScenes test sample, resized + bottom-cropped."""
    from projects.spot_occ.datasets.io import load_v2_info_cameras
    calib = load_v2_info_cameras(NUS_INFO)
    cam2img, cam2lidar = calib['cam2img'], calib['cam2lidar']
    scale = image_size[1] / 1600
    aug = np.eye(4)
    aug[0, 0] = aug[1, 1] = scale
    aug[1, 3] = image_size[0] - 900 * scale
    cameras = dict(
        cam2img=np.stack(cam2img),
        cam2lidar=np.stack(cam2lidar),
        img_aug_matrix=np.repeat(aug[None], len(cam2img), 0))
    cameras = {k: torch.tensor(v, dtype=torch.float32)[None] for k, v in cameras.items()}
    cameras['bda_matrix'] = torch.eye(4)[None]
    return {k: v.to(device) for k, v in cameras.items()}


def build_stages(model, img, cameras):
    """Stage name -> callable taking the previous stage's output."""
    from projects.spot_occ.models.view_transformers.lss_functional import (camera_params_vector,
                                                                           frustum_to_lidar,
                                                                           lift_splat)
    vt = model.view_transformer

    def depth_net(feats):
        params = camera_params_vector(cameras['cam2img'], cameras['cam2lidar'],
                                      cameras['img_aug_matrix'], cameras['bda_matrix'])
        logits, context = vt.depth_net(feats.flatten(0, 1), params.flatten(0, 1))
        return logits.softmax(1), context

    def geometry(outputs):
        points = frustum_to_lidar(vt.frustum, cameras['cam2img'], cameras['cam2lidar'],
                                  cameras['img_aug_matrix'], cameras['bda_matrix'])
        return points.flatten(1, 4), *outputs

    return [
        ('image backbone + neck', lambda _: model.extract_img_feat(img)),
        ('lss depth net', depth_net),
        ('lss geometry', geometry),
        ('lss lift-splat',
         lambda pdc: lift_splat(pdc[1], pdc[2], pdc[0], vt.point_cloud_range, vt.grid_size)),
        ('sparse encoder', model.sparse_encoder),
        ('sparse pyramid', model.sparse_pyramid),
    ]


def run(args) -> dict:
    from mmdet3d.registry import MODELS

    import projects.spot_occ  # noqa: F401
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cfg = Config.fromfile(args.config)
    cfg.model.img_backbone.init_cfg = None
    model = MODELS.build(cfg.model).to(device).eval()
    image_size = model.view_transformer.image_size
    img = torch.randn(1, 6, 3, *image_size, device=device)
    stages = build_stages(model, img, nuscenes_cameras(image_size, device))
    times = {name: [] for name, _ in stages}
    memory, info = {}, {}
    meter = PeakMemory(device)
    with torch.no_grad():
        for repeat in range(args.repeats + 1):
            value = None
            for name, stage in stages:
                with meter.measure():
                    start = time.perf_counter()
                    value = stage(value)
                    if device.type == 'cuda':
                        torch.cuda.synchronize()
                    elapsed = time.perf_counter() - start
                if repeat:  # the first pass is a warm-up
                    times[name].append(elapsed)
                    memory[name] = max(memory.get(name, 0), meter.peak)
                if name == 'lss lift-splat':
                    info['active LSS voxels'] = int(value.coords.shape[0])
                if name == 'sparse pyramid':
                    info['pyramid voxels (coarse to fine, mask features)'] = [
                        int(v.coords.shape[0]) for v in value[0]
                    ] + [int(value[1].coords.shape[0])]
    medians = {name: statistics.median(v) * 1e3 for name, v in times.items()}
    lss = sum(v for k, v in medians.items() if k.startswith('lss'))
    return dict(
        config=args.config,
        device=str(device),
        threads=torch.get_num_threads(),
        image_size=list(image_size),
        ms=medians,
        peak_mb={
            k: v / 2**20
            for k, v in memory.items()
        },
        lss_total_ms=lss,
        lift_splat_share_of_lss=medians['lss lift-splat'] / lss,
        **info)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--config', default=osp.join(REPO_ROOT, 'configs', 'spot_occ_nusc.py'))
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--device', default='cpu')
    parser.add_argument('--threads', type=int, default=0, help='torch threads (0 = default)')
    parser.add_argument('--json', help='write the result here too')
    args = parser.parse_args(argv)
    result = run(args)
    for name, ms in result['ms'].items():
        print(f'{name:28s} {ms:10.1f} ms   peak +{result["peak_mb"][name]:8.1f} MB')
    print(f'{"lss total":28s} {result["lss_total_ms"]:10.1f} ms   lift-splat share '
          f'{100 * result["lift_splat_share_of_lss"]:.1f}%')
    for key in ('active LSS voxels', 'pyramid voxels (coarse to fine, mask features)'):
        print(f'{key}: {result[key]}')
    if args.json:
        from projects.spot_occ.atomic_files import write_json
        write_json(args.json, result)
    return result


if __name__ == '__main__':
    main()
