"""Pure geometry: augmentation matrices, flips, projection and its inverse."""
import cv2
import numpy as np

from projects.spot_occ.datasets.transforms.geometry import (augment_image, crop_flip_rotate_matrix,
                                                            depth_map_from_points, flip_bda_matrix,
                                                            flip_grid, pixels_to_lidar,
                                                            project_points, resize_matrix,
                                                            to_img_aug_matrix)


def _find_dot(image):
    """Centroid (u, v) of the bright pixels of an RGB image."""
    rows, cols = np.nonzero(image[..., 0] > 128)
    return np.array([cols.mean(), rows.mean()])


def test_dot_lands_where_matrix_says():
    src = np.zeros((90, 160, 3), np.uint8)
    dot = (101, 37)  # (u, v)
    cv2.circle(src, dot, 3, (255, 255, 255), -1)
    resized_hw, final_hw = (72, 128), (64, 100)
    for flip in (False, True):
        for rotate in (0., 5.4, -5.4):
            post = crop_flip_rotate_matrix((13, resized_hw[0] - final_hw[0]), flip, rotate,
                                           final_hw)
            out = augment_image(src, resized_hw, post, final_hw)
            pixel_map = post @ resize_matrix(src.shape[:2], resized_hw)
            expected = (pixel_map @ [dot[0], dot[1], 1.])[:2]
            np.testing.assert_allclose(_find_dot(out), expected, atol=0.6)


def test_flip_twice_is_identity():
    flip = crop_flip_rotate_matrix((0, 0), True, 0., (10, 20))
    np.testing.assert_allclose(flip @ flip, np.eye(3), atol=1e-12)
    image = np.random.RandomState(0).randint(0, 255, (10, 20, 3)).astype(np.uint8)
    once = augment_image(image, (10, 20), flip, (10, 20))
    np.testing.assert_array_equal(once, image[:, ::-1])
    np.testing.assert_array_equal(augment_image(once, (10, 20), flip, (10, 20)), image)


def test_img_aug_matrix_acts_on_pixels_not_depth():
    pixel_map = np.array([[0.5, 0.1, 3.], [-0.1, 0.5, -7.], [0., 0., 1.]])
    aug = to_img_aug_matrix(pixel_map)
    out = aug @ [10., 20., 33., 1.]
    np.testing.assert_allclose(out[:2], (pixel_map @ [10., 20., 1.])[:2])
    assert out[2] == 33. and out[3] == 1.


def test_bda_flip_matches_grid_flip():
    pcr = [0., -25.6, -2., 51.2, 25.6, 4.4]
    voxel = 0.2
    grid = np.zeros((256, 256, 32), np.uint8)
    index = np.array([10, 200, 3])
    grid[tuple(index)] = 7
    for flips in ([True, False, False], [False, True, True], [True, True, True]):
        bda = flip_bda_matrix(flips, pcr)
        centre = (index + 0.5) * voxel + np.array(pcr[:3])
        moved = (bda @ np.append(centre, 1.))[:3]
        new_index = np.floor((moved - np.array(pcr[:3])) / voxel).astype(int)
        flipped = flip_grid(grid, flips)
        assert flipped[tuple(new_index)] == 7 and np.count_nonzero(flipped) == 1
        np.testing.assert_allclose(bda @ bda, np.eye(4), atol=1e-12)
    assert flip_grid(grid, [False] * 3) is grid


def _camera():
    cam2img = np.eye(4)
    cam2img[:3, :3] = [[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]]
    cam2lidar = np.eye(4)
    cam2lidar[:3, :3] = [[0., 0., 1.], [-1., 0., 0.], [0., -1., 0.]]  # camera looks along +x
    cam2lidar[:3, 3] = [1., 0., 1.5]
    return cam2img @ np.linalg.inv(cam2lidar)


def test_project_then_unproject_roundtrip():
    lidar2img = _camera()
    aug = to_img_aug_matrix(
        crop_flip_rotate_matrix((5, 30), True, 4., (200, 300)) @ resize_matrix((480, 640),
                                                                               (240, 320)))
    points = np.array([[10., 2., 0.5], [20., -3., 1.], [5., 0., 2.]])
    uvd = project_points(points, lidar2img, aug)
    bda = flip_bda_matrix([True, False, True], [-51.2, -51.2, -5., 51.2, 51.2, 3.])
    back = pixels_to_lidar(uvd, lidar2img, aug, bda)
    expected = (np.c_[points, np.ones(3)] @ bda.T)[:, :3]
    np.testing.assert_allclose(back, expected, atol=1e-9)


def test_depth_map_nearest_wins_and_range():
    lidar2img = _camera()
    aug = np.eye(4)
    # two points on the optical axis ray of pixel (320, 240) at depth 9 and 4, one too far
    points = np.array([[10., 0., 1.5], [5., 0., 1.5], [70., 0., 1.5], [-10., 0., 1.5]])
    depth = depth_map_from_points(points, lidar2img, aug, (480, 640), 1., 60.)
    assert depth.dtype == np.float32 and depth.shape == (480, 640)
    assert np.count_nonzero(depth) == 1
    np.testing.assert_allclose(depth[240, 320], 4.)
    empty = depth_map_from_points(np.zeros((0, 3)), lidar2img, aug, (480, 640), 1., 60.)
    assert not empty.any()
