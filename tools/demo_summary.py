"""The closing table of ``make demo``: the trained model beside its controls on the same scenes.

    python tools/demo_summary.py --model metrics.json [--baseline NAME=FILE ...] \
        [--baselines FILE ...] [--out baselines.json] [--classes manmade car] [--start SECONDS]

``--model`` and each ``--baseline NAME=FILE`` are ``metrics.json`` files of
``tools/test.py --out`` (e.g. ``no_cameras`` from ``tools/test.py --no-cameras``);
``--baselines`` files hold ``{name: metrics}`` (``tools/trivial_baselines.py --out``). Every
predictor must carry the model's keys (``LM_IoU_<l>`` excepted: only query models have them),
else the tool stops naming the file and the missing keys. ``--out`` writes all baselines as one
``{name: metrics}`` JSON. The table has one row per predictor (the model first, then the
baselines in the order given) with SC IoU, SSC mIoU and the IoU of each ``--classes`` name;
``--start`` (Unix seconds) adds the wall time since then.
"""
import argparse
import json
import time
from typing import Dict, List, Sequence

from _launch import REPO_ROOT  # noqa: F401  (puts the repo root on sys.path)

Metrics = Dict[str, float]
OPTIONAL_PREFIXES = ('LM_IoU_', )


def read_json(path: str) -> dict:
    """The JSON object in ``path``; errors name the file."""
    try:
        with open(path) as file:
            content = json.load(file)
    except (OSError, ValueError) as err:
        raise SystemExit(f'{path}: cannot read the metrics JSON ({err})')
    if not isinstance(content, dict):
        raise SystemExit(f'{path}: expected a JSON object, got {type(content).__name__}')
    return content


def check_keys(reference: Metrics, metrics: Metrics, where: str) -> None:
    """Stop when ``metrics`` lacks a key of ``reference`` (optional prefixes excepted)."""
    missing = sorted(
        key for key in reference if key not in metrics and not key.startswith(OPTIONAL_PREFIXES))
    if missing:
        raise SystemExit(f'{where}: lacks the keys {missing} of the model metrics')


def collect_baselines(model: Metrics, named: Sequence[str],
                      grouped: Sequence[str]) -> Dict[str, Metrics]:
    """``{name: metrics}`` of ``NAME=FILE`` entries, then of ``{name: metrics}`` files."""
    baselines = {}
    for entry in named:
        name, sep, path = entry.partition('=')
        if not sep or not name or not path:
            raise SystemExit(f'--baseline expects NAME=FILE, got {entry!r}')
        baselines[name] = read_json(path)
        check_keys(model, baselines[name], path)
    for path in grouped:
        for name, metrics in read_json(path).items():
            if not isinstance(metrics, dict):
                raise SystemExit(f'{path}: {name!r} is not a metrics object')
            check_keys(model, metrics, f'{path} ({name})')
            baselines[name] = metrics
    return baselines


# (metric key, title) of the headline columns; the class columns' key prefix
SSC_COLUMNS = ([('SC_IoU', 'SC IoU'), ('SSC_mIoU', 'SSC mIoU')], 'IoU_')
OCC3D_COLUMNS = ([('mIoU_camera_mask', 'mIoU cam'), ('mIoU_no_mask', 'mIoU all'),
                  ('RayIoU', 'RayIoU')], 'IoU_camera_mask_')


def format_table(rows: Dict[str, Metrics], classes: Sequence[str]) -> str:
    """One line per predictor: SC IoU, SSC mIoU and the IoU of each class (percent); for the
    Occ3D metric the mIoU inside the camera mask, without a mask, RayIoU and the class IoUs
    inside the camera mask."""
    first = next(iter(rows.values()))
    headline, prefix = OCC3D_COLUMNS if 'mIoU_camera_mask' in first else SSC_COLUMNS
    unknown = [name for name in classes if f'{prefix}{name}' not in first]
    if unknown:
        known = [key[len(prefix):] for key in first if key.startswith(prefix)]
        raise SystemExit(f'--classes: no IoU of {unknown} in the metrics (classes: {known})')
    columns: List[str] = [key for key, _ in headline] + [f'{prefix}{name}' for name in classes]
    titles = [title for _, title in headline] + list(classes)
    widths = [max(8, len(title)) for title in titles]
    lines = [f'{"predictor":12s} ' + ' '.join(f'{t:>{w}s}' for t, w in zip(titles, widths))]
    for name, metrics in rows.items():
        cells = [f'{metrics[column]:{width}.2f}' for column, width in zip(columns, widths)]
        lines.append(f'{name:12s} ' + ' '.join(cells))
    return '\n'.join(lines)


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--model', required=True, help='metrics.json of tools/test.py')
    parser.add_argument(
        '--baseline', action='append', default=[], help='NAME=FILE, a tools/test.py metrics JSON')
    parser.add_argument('--baselines', action='append', default=[], help='a {name: metrics} JSON')
    parser.add_argument('--out', help='write the baselines as one {name: metrics} JSON')
    parser.add_argument('--classes', nargs='*', default=[], help='classes to show the IoU of')
    parser.add_argument('--start', type=float, help='start time (Unix seconds) of the run')
    parser.add_argument(
        '--title', default='held-out synthetic scenes', help='what the scores are of')
    args = parser.parse_args(argv)

    model = read_json(args.model)
    baselines = collect_baselines(model, args.baseline, args.baselines)
    if args.out:
        from projects.spot_occ.atomic_files import write_json
        write_json(args.out, baselines)
    table = format_table({'model': model, **baselines}, args.classes)
    print(f'\n== demo summary ({args.title})\n{table}')
    if args.start is not None:
        print(f'wall time {time.time() - args.start:.0f} s')
    return table


if __name__ == '__main__':
    main()
