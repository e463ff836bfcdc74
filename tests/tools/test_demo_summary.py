"""tools/demo_summary.py on hand-written metrics files: the merged baselines JSON, the table
rows and columns, and the errors for a predictor with other keys or an unknown class."""
import contextlib
import io
import json
import os.path as osp
import sys

import pytest

from tests.conftest import REPO_ROOT

sys.path.append(osp.join(REPO_ROOT, 'tools'))  # appended: tools/test.py must not shadow `test`
import demo_summary  # noqa: E402

CLASSES = ('car', 'manmade', 'vegetation')


def metrics(sc_iou, miou, **per_class):
    scores = dict(SC_IoU=sc_iou, SC_Precision=50.0, SC_Recall=40.0, SSC_mIoU=miou)
    scores.update({f'IoU_{name}': per_class.get(name, 0.0) for name in CLASSES})
    return scores


def write(path, content):
    path.write_text(json.dumps(content))
    return str(path)


@pytest.fixture
def files(tmp_path):
    model = dict(metrics(55.0, 10.5, car=3.25, manmade=12.0), LM_IoU_1=80.0)
    return dict(
        model=write(tmp_path / 'metrics.json', model),
        no_cameras=write(tmp_path / 'no_cameras.json', metrics(50.0, 7.0, manmade=1.5)),
        trivial=write(tmp_path / 'trivial.json',
                      dict(majority=metrics(54.0, 7.5, manmade=2.0), all_empty=metrics(0.0, 0.0))),
        out=str(tmp_path / 'baselines.json'))


def run(argv):
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        demo_summary.main(argv)
    return stdout.getvalue()


def test_table_and_merged_baselines(files):
    stdout = run([
        '--model', files['model'], '--baseline', f'no_cameras={files["no_cameras"]}', '--baselines',
        files['trivial'], '--out', files['out'], '--classes', 'manmade', 'car', '--start', '0'
    ])
    lines = stdout.strip().splitlines()
    header = lines.index(next(line for line in lines if line.startswith('predictor')))
    assert lines[header].split() == ['predictor', 'SC', 'IoU', 'SSC', 'mIoU', 'manmade', 'car']
    rows = [line.split() for line in lines[header + 1:header + 5]]
    assert rows == [
        ['model', '55.00', '10.50', '12.00', '3.25'],
        ['no_cameras', '50.00', '7.00', '1.50', '0.00'],
        ['majority', '54.00', '7.50', '2.00', '0.00'],
        ['all_empty', '0.00', '0.00', '0.00', '0.00'],
    ]
    assert lines[-1].startswith('wall time ') and lines[-1].endswith(' s')
    with open(files['out']) as file:
        merged = json.load(file)
    assert list(merged) == ['no_cameras', 'majority', 'all_empty']
    assert merged['no_cameras'] == metrics(50.0, 7.0, manmade=1.5)
    assert merged['all_empty'] == metrics(0.0, 0.0)


def test_predictor_without_a_model_key_stops(files, tmp_path):
    partial = metrics(50.0, 7.0)
    del partial['IoU_vegetation']
    path = write(tmp_path / 'partial.json', partial)
    with pytest.raises(SystemExit, match=r"partial.json: lacks the keys \['IoU_vegetation'\]"):
        run(['--model', files['model'], '--baseline', f'no_cameras={path}'])
    with pytest.raises(SystemExit, match=r'trivial.json \(empty\): lacks'):
        run([
            '--model', files['model'], '--baselines',
            write(tmp_path / 'trivial.json', dict(empty=partial))
        ])
    with pytest.raises(SystemExit, match='NAME=FILE'):
        run(['--model', files['model'], '--baseline', files['no_cameras']])


def test_unknown_class_and_unreadable_file_stop(files, tmp_path):
    with pytest.raises(SystemExit, match=r"no IoU of \['building'\].*'manmade'"):
        run(['--model', files['model'], '--classes', 'building'])
    with pytest.raises(SystemExit, match='missing.json: cannot read'):
        run(['--model', str(tmp_path / 'missing.json')])


def test_occ3d_metrics_get_the_camera_mask_and_ray_columns(tmp_path):

    def occ3d(cam, everywhere, ray, car):
        return {
            'mIoU_camera_mask': cam,
            'mIoU_no_mask': everywhere,
            'RayIoU': ray,
            'IoU_camera_mask_car': car,
            'IoU_no_mask_car': 0.0
        }

    model = write(tmp_path / 'model.json', occ3d(30.0, 20.0, 25.0, 12.5))
    trivial = write(tmp_path / 'trivial.json', dict(majority=occ3d(10.0, 8.0, 5.0, 0.0)))
    lines = run(['--model', model, '--baselines', trivial, '--classes', 'car']).splitlines()
    header = lines.index(next(line for line in lines if line.startswith('predictor')))
    assert lines[header].split() == ['predictor', 'mIoU', 'cam', 'mIoU', 'all', 'RayIoU', 'car']
    assert lines[header + 1].split() == ['model', '30.00', '20.00', '25.00', '12.50']
    assert lines[header + 2].split() == ['majority', '10.00', '8.00', '5.00', '0.00']
