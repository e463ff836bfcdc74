"""tools/benchmark.py pipeline: every step of the demo's train pipeline is timed on a tiny
synthetic world (no timing is asserted)."""
import json
import os.path as osp
import sys

from tests.conftest import REPO_ROOT
from tests.tools.test_overfit import tiny_train_options

sys.path.append(osp.join(REPO_ROOT, 'tools'))  # tools/benchmark.py imports _launch by name
from tools import benchmark  # noqa: E402


def test_pipeline_benchmark_times_every_step(tiny_demo_root, tmp_path, capsys):
    out = tmp_path / 'pipeline.json'
    config = osp.join(REPO_ROOT, 'configs', 'spot_occ_demo.py')
    options = tiny_train_options(tiny_demo_root)
    results = benchmark.main(['pipeline', config, '--samples', '2', '--json', str(out), *options])
    assert json.loads(out.read_text()) == results
    assert results.pop('samples') == 2
    steps = [name.split(':')[1] for name in results if name != 'total']
    assert steps[0] == 'LoadMultiViewImages' and 'LoadDepthFromPoints' in steps
    assert all(row['max_ms'] >= row['median_ms'] > 0 for row in results.values())
    assert 'total' in capsys.readouterr().out
