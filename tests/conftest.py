import os.path as osp
import sys

REPO_ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))
if REPO_ROOT not in sys.path:
    sys.path.insert(0, REPO_ROOT)
# Real nuScenes / KITTI files from MMDetection3D 1.4's test fixtures (see its README.md).
REAL_SAMPLES = osp.join(REPO_ROOT, 'tests', 'data', 'real_samples')


def _devices():
    import pytest
    import torch
    cuda = pytest.param(
        'cuda',
        marks=[
            pytest.mark.cuda,
            pytest.mark.skipif(
                not torch.cuda.is_available(), reason='no CUDA device on this machine')
        ])
    return ['cpu', cuda]


# @pytest.mark.parametrize('device', DEVICES): the test on CPU and, where there is one, on CUDA
DEVICES = _devices()
