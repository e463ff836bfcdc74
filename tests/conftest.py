import os.path as osp
import sys

import pytest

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


@pytest.fixture(scope='session')
def tiny_demo_root(tmp_path_factory):
    """A 2-train / 1-val synthetic world in the nuScenes layout at the demo's range (64x64x8
    grid, 32x96 images): the root that ``tests.tools.test_overfit.tiny_options`` sizes the demo
    config to. Shared by every test that trains the demo config at tiny size."""
    from tools import make_demo_data
    out = str(tmp_path_factory.mktemp('tiny_demo'))
    make_demo_data.main([
        '--out', out, '--num-train', '2', '--num-val', '1', '--grid', '64', '64', '8', '--img-size',
        '32', '96', '--azimuth', '128', '--format', 'nuscenes', '--nuscenes-range-scale', '0.5'
    ])
    return osp.join(out, 'nuscenes')
