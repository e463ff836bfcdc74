"""FlatImages, the no-cameras control: flat grey images of the input shapes and dtype, the
other keys untouched, for the 1 camera of KITTI and the 6 of nuScenes."""
import cv2
import numpy as np
import pytest

from projects.spot_occ.datasets.transforms import FlatImages, LoadMultiViewImages


def _images(num_cameras, height=5, width=7):
    rng = np.random.default_rng(num_cameras)
    return [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(num_cameras)]


@pytest.mark.parametrize('num_cameras', [1, 6])
def test_every_image_flat_with_its_shape_and_dtype(num_cameras):
    images = _images(num_cameras)
    paths = [f'cam_{i}.png' for i in range(num_cameras)]
    aug = np.tile(np.eye(4, dtype=np.float32), (num_cameras, 1, 1))
    results = FlatImages()(
        dict(img=[image.copy() for image in images], img_paths=paths, img_aug_matrix=aug))
    assert isinstance(results['img'], list) and len(results['img']) == num_cameras
    for flat, image in zip(results['img'], images):
        assert flat.shape == image.shape and flat.dtype == np.uint8
        assert (flat == 128).all()
    assert results['flat_images'] == paths
    assert results['img_paths'] == paths and results['img_aug_matrix'] is aug


@pytest.mark.parametrize('num_cameras', [1, 6])
def test_stacked_images_and_value(num_cameras):
    images = np.stack(_images(num_cameras, 4, 6))  # (N, H, W, 3)
    results = FlatImages(value=0)(dict(img=images))
    assert isinstance(results['img'], np.ndarray)
    assert results['img'].shape == images.shape and results['img'].dtype == np.uint8
    assert not results['img'].any()
    assert results['flat_images'] == list(range(num_cameras))


def test_after_loading_images_of_different_sizes(tmp_path):
    """As in a pipeline: after LoadMultiViewImages, each camera keeps its own size."""
    sizes = [(9, 16), (12, 20)]
    paths = []
    for i, (height, width) in enumerate(sizes):
        paths.append(str(tmp_path / f'{i}.png'))
        cv2.imwrite(paths[-1], np.full((height, width, 3), 30, np.uint8))
    results = LoadMultiViewImages(num_cameras=2)(dict(img_paths=paths))
    results = FlatImages(value=200)(results)
    assert [image.shape for image in results['img']] == [(9, 16, 3), (12, 20, 3)]
    assert all((image == 200).all() for image in results['img'])
    assert results['ori_shape'] == sizes and results['flat_images'] == paths


def test_errors():
    with pytest.raises(ValueError, match='value must be in'):
        FlatImages(value=256)
    with pytest.raises(TypeError):
        FlatImages(128)  # keyword-only
    with pytest.raises(KeyError, match='after LoadMultiViewImages'):
        FlatImages()(dict(sample_idx=4))
