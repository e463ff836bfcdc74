"""tools/gpu_check.sh on this machine: with no GPU it reports the CUDA tests as skipped, for
that reason, and stops before the GPU benchmarks, exiting 0."""
import json
import os
import subprocess
import sys

import pytest
import torch

from tests.conftest import REPO_ROOT


@pytest.mark.slow
@pytest.mark.skipif(torch.cuda.is_available(), reason='runs the real GPU check on a GPU machine')
def test_gpu_check_without_gpu_skips_cuda_tests_and_says_why(tmp_path):
    env = dict(os.environ, GPU_CHECK_OUT=str(tmp_path), PYTHON=sys.executable)
    result = subprocess.run(['bash', os.path.join(REPO_ROOT, 'tools', 'gpu_check.sh')],
                            cwd=REPO_ROOT,
                            env=env,
                            capture_output=True,
                            text=True,
                            timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'no CUDA device on this machine' in result.stdout
    log = (tmp_path / 'tests_cuda.log').read_text()
    assert 'skipped' in log and 'failed' not in log and ' passed' not in log
    assert json.loads((tmp_path / 'tests_cuda.status.json').read_text())['rc'] == 0
    assert not (tmp_path / 'head_nus.json').exists()
