"""tools/train.py, tools/test.py, --resume and tools/dist_train.sh on a tiny registered model
(tests/tools/toy_components.py), each as a user would run them."""
import json
import os
import os.path as osp
import subprocess
import sys

import pytest
import torch

from tests.conftest import REPO_ROOT

CONFIG = osp.join(REPO_ROOT, 'tests', 'data', 'toy_config.py')


def run_tool(*args, env=None, timeout=300):
    cmd = [sys.executable, osp.join(REPO_ROOT, 'tools', args[0]), *args[1:]]
    if args[0].endswith('.sh'):
        cmd = ['bash', *cmd[1:]]
    full_env = dict(os.environ, PYTHON=sys.executable, OMP_NUM_THREADS='1', **(env or {}))
    proc = subprocess.run(
        cmd, cwd=REPO_ROOT, env=full_env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f'{" ".join(cmd)} failed:\n{proc.stdout[-3000:]}\n' \
                                 f'{proc.stderr[-6000:]}'
    return proc.stdout + proc.stderr


def checkpoint_iter(path):
    return torch.load(path, map_location='cpu', weights_only=False)['meta']['iter']


@pytest.fixture(scope='module')
def trained(tmp_path_factory):
    work_dir = str(tmp_path_factory.mktemp('train'))
    log = run_tool('train.py', CONFIG, '--work-dir', work_dir)
    return work_dir, log


def test_train_writes_checkpoints(trained):
    work_dir, log = trained
    assert checkpoint_iter(osp.join(work_dir, 'iter_2.pth')) == 2
    assert checkpoint_iter(osp.join(work_dir, 'iter_4.pth')) == 4
    assert 'Iter(train) [4/4]' in log


def test_test_tool_evaluates_checkpoint(trained, tmp_path):
    work_dir, _ = trained
    out = str(tmp_path / 'metrics.json')
    log = run_tool('test.py', CONFIG, osp.join(work_dir, 'iter_4.pth'), '--work-dir', str(tmp_path),
                   '--out', out)
    metrics = json.load(open(out))
    assert metrics['count'] == 16, log
    assert metrics['mse'] >= 0


def test_resume_continues_iteration_count(trained, tmp_path):
    work_dir, _ = trained
    log = run_tool('train.py', CONFIG, '--work-dir', str(tmp_path), '--resume',
                   osp.join(work_dir, 'iter_2.pth'), '--cfg-options', 'train_cfg.max_iters=6')
    assert 'resumed epoch: 0, iter: 2' in log
    assert 'Iter(train) [3/6]' in log and 'Iter(train) [1/6]' not in log
    assert checkpoint_iter(str(tmp_path / 'iter_6.pth')) == 6


def test_dist_train_two_gloo_processes(tmp_path):
    log = run_tool(
        'dist_train.sh',
        CONFIG,
        '2',
        '--work-dir',
        str(tmp_path),
        env=dict(PORT=str(29500 + os.getpid() % 1000)))
    if not torch.cuda.is_available():
        assert 'distributed backend nccl -> gloo' in log
    assert "'backend': 'gloo'" in log or torch.cuda.is_available()
    assert 'Distributed training: True' in log
    assert 'world_size: 2.0000' in log
    # 16 samples over 2 ranks x batch 2: the 4 iterations consume 16 samples in total
    assert checkpoint_iter(str(tmp_path / 'iter_4.pth')) == 4


def test_amp_trains_in_bfloat16_on_cpu(tmp_path):
    """``--amp`` on a machine without CUDA: ``AutocastOptimWrapper`` (bf16), and it trains."""
    if torch.cuda.is_available():
        pytest.skip('on CUDA --amp is fp16 AmpOptimWrapper (tests/models/test_autocast.py)')
    log = run_tool('train.py', CONFIG, '--work-dir', str(tmp_path), '--amp')
    assert '--amp: AutocastOptimWrapper' in log
    assert osp.exists(osp.join(tmp_path, 'iter_4.pth'))
