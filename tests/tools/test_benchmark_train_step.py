"""tools/benchmark.py train_step at tiny size: it builds the config's model, optimiser and train
loader, runs timed training iterations and reports positive times (no timing is asserted)."""
import os.path as osp

import pytest

from tests.conftest import REPO_ROOT
from tests.tools.test_overfit import tiny_options
from tools import make_demo_data
from tools.benchmarks import train_step


@pytest.fixture(scope='module')
def tiny_root(tmp_path_factory):
    out = str(tmp_path_factory.mktemp('train_step'))
    make_demo_data.main([
        '--out', out, '--num-train', '2', '--num-val', '1', '--grid', '64', '64', '8', '--img-size',
        '32', '96', '--azimuth', '128', '--format', 'nuscenes', '--nuscenes-range-scale', '0.5'
    ])
    return osp.join(out, 'nuscenes')


def test_train_step_reports_every_timed_iteration(tiny_root, tmp_path):
    options = tiny_options(tiny_root)
    options += [
        f'train_dataloader.dataset.data_root={tiny_root}/',
        f'train_dataloader.dataset.occ_root={osp.join(tiny_root, "nuScenes-Occupancy")}',
        'train_dataloader.dataset.cameras=[CAM_FRONT]'
    ]
    result = train_step.main([
        osp.join(REPO_ROOT, 'configs', 'spot_occ_demo.py'), '--iters', '2', '--warmup', '1',
        '--json',
        str(tmp_path / 'step.json'), '--work-dir',
        str(tmp_path)
    ] + options)
    assert len(result['times_s']) == 2 and min(result['times_s']) > 0
    assert result['q1_s'] <= result['median_s'] <= result['q3_s']
    assert (tmp_path / 'step.json').is_file()
