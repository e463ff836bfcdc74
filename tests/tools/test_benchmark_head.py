"""tools/benchmarks/head.py end to end at the tiny scale: every variant's worker runs, JSON."""
import json

import pytest

from tools.benchmarks import head as bench


def test_head_benchmark_writes_every_variant(tmp_path, capsys):
    out = tmp_path / 'head.json'
    flat = bench.main([
        '--dataset', 'tiny', '--variants', 'spot', 'masked', '--repeats', '1', '--warmup', '0',
        '--threads', '1', '--json',
        str(out)
    ])
    assert json.loads(out.read_text()) == flat
    assert set(flat) == {
        f'tiny/{v}/{s}'
        for v in ('spot', 'masked')
        for s in ('decoder', 'predict')
    }
    for result in flat.values():
        assert result['median_ms'] > 0 and result['cpu_ms'] > 0 and result['peak_mb'] >= 0
    printed = capsys.readouterr().out
    assert '== tiny ==' in printed and 'masked/x time' in printed


def test_unknown_scope_of_a_mode_stops_the_tool():
    args = bench.parse_args(['--dataset', 'tiny', '--scopes', 'train_step'])
    with pytest.raises(SystemExit, match='do not exist in inference mode'):
        bench.select_scopes(args, *bench.build_case(args, 'tiny', 'spot'))
    train = bench.parse_args(['--dataset', 'tiny', '--mode', 'train', '--dn'])
    assert list(bench.select_scopes(train, *bench.build_case(train, 'tiny',
                                                             'spot'))) == ['train_step']


def test_topk_ratio_reaches_the_spot_variants_only():
    args = bench.parse_args(['--dataset', 'tiny', '--topk-ratio', '0.02'])
    spot_head = bench.build_case(args, 'tiny', 'spot')[0]
    masked_head = bench.build_case(args, 'tiny', 'masked')[0]
    default_head = bench.build_case(bench.parse_args(['--dataset', 'tiny']), 'tiny', 'spot')[0]
    ratios = {m.topk_ratio for m in spot_head.modules() if hasattr(m, 'topk_ratio')}
    assert ratios == {0.02}
    assert {m.topk_ratio for m in default_head.modules() if hasattr(m, 'topk_ratio')} == {0.08}
    assert not any(hasattr(m, 'topk_ratio') for m in masked_head.modules())
