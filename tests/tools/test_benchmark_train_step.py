"""tools/benchmark.py train_step at tiny size: it builds the config's model, optimiser and train
loader, runs timed training iterations and reports positive times (no timing is asserted)."""
import os.path as osp

from tests.conftest import REPO_ROOT
from tests.tools.test_overfit import tiny_train_options
from tools.benchmarks import train_step


def test_train_step_reports_every_timed_iteration(tiny_demo_root, tmp_path):
    options = tiny_train_options(tiny_demo_root)
    result = train_step.main([
        osp.join(REPO_ROOT, 'configs', 'spot_occ_demo.py'), '--iters', '2', '--warmup', '1',
        '--json',
        str(tmp_path / 'step.json'), '--work-dir',
        str(tmp_path), '--stages'
    ] + options)
    assert len(result['times_s']) == 2 and min(result['times_s']) > 0
    assert result['q1_s'] <= result['median_s'] <= result['q3_s']
    assert (tmp_path / 'step.json').is_file()
    stages = result['stages_median_s']  # every stage of the forward ran, within the step
    assert {'img_backbone', 'view_transformer', 'sparse_encoder',
            'occ_head.criterion'} <= set(stages)
    top_level = sum(t for name, t in stages.items() if '.' not in name)
    assert 0 < top_level <= max(result['times_s'])
