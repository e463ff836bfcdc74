"""OccupancyMetric over two gloo processes equals one process on all samples."""
import os
import pickle
import socket

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from projects.spot_occ.evaluation import OccupancyMetric

CLASSES = ('empty', 'a', 'b', 'c', 'd')
NUM_SAMPLES = 5  # odd: the second rank gets a padded duplicate, as DefaultSampler does


def _samples():
    rng = np.random.default_rng(0)
    samples = []
    for idx in range(NUM_SAMPLES):
        gt = rng.integers(0, 5, (6, 5, 4)).astype(np.uint8)
        gt[rng.random(gt.shape) < 0.1] = 255
        pred = np.where(rng.random(gt.shape) < 0.5, gt % 255, rng.integers(0, 5, gt.shape))
        masks = torch.from_numpy(rng.random((3, 4, 10)) < 0.5)  # (L, Q, V)
        samples.append(
            dict(
                pred_occ=torch.from_numpy(pred.astype(np.uint8)),
                gt_occ=torch.from_numpy(gt),
                layer_masks=masks,
                sample_idx=idx))
    return samples


def _rank_indices(rank, world_size):
    """Interleaved indices padded to equal length, like mmengine's DefaultSampler."""
    per_rank = -(-NUM_SAMPLES // world_size)
    padded = list(range(NUM_SAMPLES)) * 2
    return padded[rank:per_rank * world_size:world_size]


def _worker(rank, world_size, port, out_path):
    os.environ.update(MASTER_ADDR='127.0.0.1', MASTER_PORT=str(port))
    dist.init_process_group('gloo', rank=rank, world_size=world_size)
    try:
        samples = _samples()
        metric = OccupancyMetric(class_names=CLASSES)
        for idx in _rank_indices(rank, world_size):
            metric.process({}, [samples[idx]])
        results = metric.evaluate(size=NUM_SAMPLES)
        with open(f'{out_path}.{rank}', 'wb') as file:
            pickle.dump(results, file)
    finally:
        dist.destroy_process_group()


def _free_port():
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


def test_two_ranks_equal_one(tmp_path):
    out_path = str(tmp_path / 'results')
    # fork: the workers inherit the imported modules (spawn re-imports mmdet3d: ~10 s each)
    mp.start_processes(
        _worker, args=(2, _free_port(), out_path), nprocs=2, join=True, start_method='fork')
    single = OccupancyMetric(class_names=CLASSES)
    single.process({}, _samples())
    expected = single.evaluate(size=NUM_SAMPLES)
    for rank in range(2):
        with open(f'{out_path}.{rank}', 'rb') as file:
            results = pickle.load(file)
        assert results.keys() == expected.keys()
        for key, value in expected.items():
            assert results[key] == pytest.approx(value, rel=1e-12), key
    assert 'LM_IoU_2' in expected and 'SSC_mIoU' in expected
