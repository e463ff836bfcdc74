"""The Occ3D ``labels.npz`` reader and writer on hand-made archives with exact expected arrays."""
import io

import numpy as np
import pytest

from projects.spot_occ.datasets import (CorruptFileError, load_occ3d_labels, occ3d_labels_path,
                                        write_occ3d_labels)
from projects.spot_occ.datasets.occ3d_io import OCC3D_SIZE

SMALL = (4, 3, 2)  # (X, Y, Z) of the hand-made grids


def _arrays(shape=SMALL):
    semantics = np.full(shape, 17, np.uint8)  # free
    semantics[1, 2, 0] = 4  # a car voxel
    semantics[3, 0, 1] = 0  # an "others" voxel
    mask_lidar = np.zeros(shape, np.uint8)
    mask_lidar[1, 2, 0] = 1
    mask_camera = np.ones(shape, np.uint8)
    mask_camera[3, 0, 1] = 0
    return dict(semantics=semantics, mask_lidar=mask_lidar, mask_camera=mask_camera)


def _save(tmp_path, name='labels.npz', **arrays):
    path = str(tmp_path / name)
    with open(path, 'wb') as file:
        np.savez_compressed(file, **arrays)
    return path


def test_reads_the_three_arrays(tmp_path):
    arrays = _arrays()
    labels = load_occ3d_labels(_save(tmp_path, **arrays), SMALL)
    assert sorted(labels) == ['mask_camera', 'mask_lidar', 'semantics']
    assert labels['semantics'].dtype == np.uint8 and labels['semantics'].shape == SMALL
    np.testing.assert_array_equal(labels['semantics'], arrays['semantics'])
    for name in ('mask_lidar', 'mask_camera'):
        assert labels[name].dtype == bool
        np.testing.assert_array_equal(labels[name], arrays[name].astype(bool))


def test_default_grid_is_occ3d(tmp_path):
    assert OCC3D_SIZE == (200, 200, 16)
    path = _save(tmp_path, **_arrays(OCC3D_SIZE))
    assert load_occ3d_labels(path)['semantics'].shape == OCC3D_SIZE
    with pytest.raises(CorruptFileError, match=r'semantics is uint8 \(200, 200, 16\), expected'):
        load_occ3d_labels(path, SMALL)


def test_write_read_round_trip(tmp_path):
    arrays = _arrays()
    path = str(tmp_path / 'gts' / 'scene-0001' / 'tok' / 'labels.npz')
    assert occ3d_labels_path(str(tmp_path / 'gts'), 'scene-0001', 'tok') == path
    write_occ3d_labels(path, arrays['semantics'], arrays['mask_lidar'].astype(bool),
                       arrays['mask_camera'])
    with np.load(path) as archive:  # stored as the Occ3D files are: three uint8 arrays
        assert {
            name: archive[name].dtype
            for name in archive.files
        } == dict.fromkeys(arrays, np.uint8)
    labels = load_occ3d_labels(path, SMALL)
    for name, array in arrays.items():
        np.testing.assert_array_equal(labels[name], array)


@pytest.mark.parametrize('edit, message', [
    (lambda a: a.pop('mask_camera'), r"lacks \['mask_camera'\]"),
    (lambda a: a.update(semantics=a['semantics'].astype(np.int64)), 'semantics is int64'),
    (lambda a: a.update(mask_lidar=a['mask_lidar'].astype(bool)), 'mask_lidar is bool'),
    (lambda a: a.update(mask_camera=a['mask_camera'][:, :, :1]), r'mask_camera is uint8 \(4, 3, 1'),
    (lambda a: a['semantics'].__setitem__((0, 0, 0), 18), r'labels outside 0\.\.17: \[18\]'),
    (lambda a: a['semantics'].__setitem__((0, 0, 0), 255), r'labels outside 0\.\.17: \[255\]'),
    (lambda a: a['mask_lidar'].__setitem__((0, 0, 0), 2), r'mask_lidar holds values other than'),
])
def test_bad_archives_name_the_file_and_the_problem(tmp_path, edit, message):
    arrays = _arrays()
    edit(arrays)
    path = _save(tmp_path, **arrays)
    with pytest.raises(CorruptFileError, match=message) as err:
        load_occ3d_labels(path, SMALL)
    assert str(err.value).startswith(f'{path}: ')


def test_not_an_archive(tmp_path):
    npy = str(tmp_path / 'labels.npz')
    with open(npy, 'wb') as file:
        np.save(file, _arrays()['semantics'])
    with pytest.raises(CorruptFileError, match='labels.npz: a single .npy array, not an .npz'):
        load_occ3d_labels(npy, SMALL)
    text = tmp_path / 'text.npz'
    text.write_text('semantics')
    with pytest.raises(CorruptFileError, match='text.npz: not a readable .npz archive'):
        load_occ3d_labels(str(text), SMALL)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **_arrays())
    (tmp_path / 'cut.npz').write_bytes(buffer.getvalue()[:-30])
    with pytest.raises(CorruptFileError, match='cut.npz: not a readable .npz archive'):
        load_occ3d_labels(str(tmp_path / 'cut.npz'), SMALL)
    with pytest.raises(FileNotFoundError, match='missing.npz: file not found'):
        load_occ3d_labels(str(tmp_path / 'missing.npz'), SMALL)


def test_writer_refuses_what_the_reader_would(tmp_path):
    arrays = _arrays()
    path = str(tmp_path / 'labels.npz')
    with pytest.raises(ValueError, match='Occ3D ids 0..17'):
        write_occ3d_labels(path, arrays['semantics'] + 1, arrays['mask_lidar'],
                           arrays['mask_camera'])
    with pytest.raises(ValueError, match='mask_camera must be 0/1'):
        write_occ3d_labels(path, arrays['semantics'], arrays['mask_lidar'],
                           arrays['mask_camera'] * 3)
