"""tools/visibility_metrics.py on a tiny synthetic world: the regenerated scenes are those on
disk, the every-voxel scores of the majority predictor are tools/trivial_baselines.py's, the
visible and hidden regions split the GT, and data generated otherwise is an error naming the
sample."""
import argparse
import contextlib
import io
import json
import os.path as osp
import sys

import pytest
import torch
from mmengine.config import DictAction

from tests.conftest import REPO_ROOT
from tests.tools.test_overfit import tiny_train_options

sys.path.append(osp.join(REPO_ROOT, 'tools'))  # the tools import their siblings by name
import _launch  # noqa: E402
import trivial_baselines  # noqa: E402
import visibility_metrics  # noqa: E402

DEMO_CONFIG = osp.join(REPO_ROOT, 'configs', 'spot_occ_demo.py')
# the generator arguments of tests/conftest.py's tiny_demo_root
TINY_DATA_ARGS = ('--num-train 2 --num-val 1 --grid 64 64 8 --img-size 32 96 --azimuth 128 '
                  '--nuscenes-range-scale 0.5')


def tiny_test_options(root: str) -> list:
    """:func:`tiny_train_options` plus the test loader on ``root``, one camera."""
    return tiny_train_options(root) + [
        f'test_dataloader.dataset.data_root={root}/',
        f'test_dataloader.dataset.occ_root={osp.join(root, "nuScenes-Occupancy")}',
        'test_dataloader.dataset.cameras=[CAM_FRONT]'
    ]


def cfg_options(options: list) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument('--cfg-options', nargs='+', action=DictAction)
    return parser.parse_args(options).cfg_options


@pytest.fixture(scope='module')
def checkpoint(tiny_demo_root, tmp_path_factory):
    """Random weights of the tiny demo model (what the regions split does not depend on)."""
    from mmdet3d.registry import MODELS
    torch.manual_seed(0)
    cfg = _launch.load_config(DEMO_CONFIG, cfg_options(tiny_test_options(tiny_demo_root)))
    path = str(tmp_path_factory.mktemp('visibility') / 'random.pth')
    torch.save(dict(state_dict=MODELS.build(cfg.model).state_dict()), path)
    return path


def run(argv):
    with contextlib.redirect_stdout(io.StringIO()) as stdout:
        result = visibility_metrics.main(argv)
    return result, stdout.getvalue()


def test_regions_split_the_scores(tiny_demo_root, checkpoint, tmp_path):
    options = tiny_test_options(tiny_demo_root)
    out = str(tmp_path / 'visibility.json')
    result, stdout = run([
        DEMO_CONFIG, checkpoint, '--data-args', TINY_DATA_ARGS, '--out', out, '--inspect',
        'driveable_surface', *options
    ])
    with contextlib.redirect_stdout(io.StringIO()):
        baselines = trivial_baselines.main([DEMO_CONFIG, *options])
    assert result['majority']['all'] == baselines['majority']
    shares = result['visible_share']
    assert shares['driveable_surface'] > 0.2  # the cameras see the road around the ego
    assert all(share is None or 0.0 <= share <= 1.0 for share in shares.values())
    assert any(share is not None and share < 1.0 for share in shares.values())  # some hidden
    for predictor in ('model', 'majority'):
        regions = result[predictor]
        assert set(regions) == {'all', 'camera_visible', 'camera_hidden'}
        assert regions['camera_visible'] != regions['camera_hidden']
    assert 'camera_visible' in stdout and 'a camera sees' in stdout
    with open(out) as file:
        assert json.load(file) == result
    inspected = result['inspect']
    gt_voxels = sum(inspected['visible_predicted_as'].values()) + sum(
        inspected['hidden_predicted_as'].values())
    assert inspected['class'] == 'driveable_surface' and gt_voxels == sum(inspected['gt_z']) > 0
    assert len(inspected['gt_z']) == len(inspected['pred_z']) == 8  # the tiny grid's z levels
    # the class with the greatest mean score at a voxel is its label unless empty by activity
    scores = inspected['mean_scores']
    assert set(scores) == set(shares) | {'empty'} and all(v >= 0 for v in scores.values())
    assert 0.0 <= inspected['owner_mask_above_half'] <= 1.0


def test_other_generator_arguments_are_an_error(tiny_demo_root, checkpoint):
    with pytest.raises(ValueError, match='GT of test sample .* none of the 1 regenerated'):
        run([
            DEMO_CONFIG, checkpoint, '--data-args', TINY_DATA_ARGS + ' --seed 7',
            *tiny_test_options(tiny_demo_root)
        ])
