"""tools/benchmark.py occ3d-metric: every scope runs on one sample and reports positive times
(no timing is asserted); the dispatcher finds the mode by its dashed name."""
import json
import os.path as osp
import sys

import pytest
import torch

from tests.conftest import REPO_ROOT
from tools.benchmarks import occ3d_metric

sys.path.append(osp.join(REPO_ROOT, 'tools'))  # tools/benchmark.py imports _launch by name
from tools import benchmark  # noqa: E402


def test_occ3d_metric_benchmark_times_every_scope(tmp_path, capsys):
    out = tmp_path / 'occ3d.json'
    results = benchmark.main(
        ['occ3d-metric', '--origins', '1', '--repeats', '1', '--warmup', '0', '--json',
         str(out)])
    assert json.loads(out.read_text()) == results
    assert set(results) == {'cpu/miou', 'cpu/ray_iou', 'cpu/sample'}
    assert all(r['median_ms'] > 0 and r['repeats'] == 1 for r in results.values())
    assert 'cpu/ray_iou' in capsys.readouterr().out


def test_random_sample_is_occ3d_shaped_train_ids():
    sample = occ3d_metric.random_sample(num_origins=3, occupied=0.05, seed=0)
    assert sample['gt'].shape == (200, 200, 16) and sample['gt'].dtype == torch.uint8
    assert int(sample['gt'].max()) <= 17 and int(sample['pred'].max()) <= 17
    assert (sample['gt'][:, :, :3] == 11).all() and sample['origins'].shape == (3, 3)
    assert sample['origins'][:, :2].abs().max() < 39


@pytest.mark.skipif(torch.cuda.is_available(), reason='checks the refusal without CUDA')
def test_cuda_without_a_gpu_stops_the_tool():
    with pytest.raises(SystemExit, match='CUDA is not available'):
        occ3d_metric.main(['--device', 'cuda'])
