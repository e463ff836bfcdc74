"""Image-space augmentation (docs/design.md sec 5) that keeps ``img_aug_matrix`` exact.

Train: resize by ``W / W0 + U(lo, hi)``, bottom crop (random horizontal offset) to the final
size, horizontal flip with probability p, rotation by U(-deg, deg). Test: resize by
``W / W0``, bottom crop centred horizontally. Each camera draws its own parameters.

Glossary: N cameras, (H0, W0) input size of a camera, (H, W) final size.
"""
from typing import Dict, Tuple

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from .geometry import augment_image, crop_flip_rotate_matrix, resize_matrix, to_img_aug_matrix

# (resized_hw, crop_xy, flip, rotate_deg)
AugParams = Tuple[Tuple[int, int], Tuple[int, int], bool, float]


@TRANSFORMS.register_module()
class ImageAugmentation(BaseTransform):
    """Resize, bottom-crop, flip and rotate every image; update ``img_aug_matrix``.

    Must run before :class:`LoadDepthFromPoints` (it raises if ``gt_depth`` exists).

    Args:
        final_size (tuple[int, int]): ``(H, W)`` of the output images.
        is_train (bool): random augmentation when True, the deterministic test resize when
            False.
        resize_jitter (tuple[float, float]): ``(lo, hi)`` of the uniform term added to the
            resize ratio at train. Defaults to (-0.06, 0.11).
        flip_ratio (float): probability of a horizontal flip at train. Defaults to 0.5.
        rotate_range (tuple[float, float]): rotation range in degrees at train.
            Defaults to (-5.4, 5.4).
    """

    def __init__(self,
                 *,
                 final_size: Tuple[int, int],
                 is_train: bool,
                 resize_jitter: Tuple[float, float] = (-0.06, 0.11),
                 flip_ratio: float = 0.5,
                 rotate_range: Tuple[float, float] = (-5.4, 5.4)) -> None:
        self.final_size = tuple(int(s) for s in final_size)
        self.is_train = is_train
        self.resize_jitter = tuple(resize_jitter)
        self.flip_ratio = flip_ratio
        self.rotate_range = tuple(rotate_range)

    def sample_params(self, src_hw: Tuple[int, int]) -> AugParams:
        """Draw ``(resized_hw, crop_xy, flip, rotate_deg)`` for one image of size ``src_hw``."""
        final_h, final_w = self.final_size
        ratio = final_w / src_hw[1]
        if self.is_train:
            ratio += np.random.uniform(*self.resize_jitter)
        resized_hw = (int(src_hw[0] * ratio), int(src_hw[1] * ratio))
        slack_w = max(0, resized_hw[1] - final_w)
        crop_x = int(np.random.uniform(0, slack_w)) if self.is_train else slack_w // 2
        crop_xy = (crop_x, resized_hw[0] - final_h)  # bottom crop (negative pads the top)
        if not self.is_train:
            return resized_hw, crop_xy, False, 0.
        flip = bool(np.random.rand() < self.flip_ratio)
        return resized_hw, crop_xy, flip, float(np.random.uniform(*self.rotate_range))

    def transform(self, results: Dict) -> Dict:
        if 'gt_depth' in results:
            raise RuntimeError('ImageAugmentation must run before LoadDepthFromPoints: '
                               'gt_depth was computed for the unaugmented images')
        images, aug_matrices = [], []
        for image, aug_matrix in zip(results['img'], results['img_aug_matrix']):
            resized_hw, crop_xy, flip, rotate_deg = self.sample_params(image.shape[:2])
            post_map = crop_flip_rotate_matrix(crop_xy, flip, rotate_deg, self.final_size)
            images.append(augment_image(image, resized_hw, post_map, self.final_size))
            pixel_map = post_map @ resize_matrix(image.shape[:2], resized_hw)  # (3, 3)
            aug_matrices.append(to_img_aug_matrix(pixel_map) @ aug_matrix)
        results['img'] = images
        results['img_aug_matrix'] = np.stack(aug_matrices).astype(np.float32)  # (N, 4, 4)
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(final_size={self.final_size}, '
                f'is_train={self.is_train}, resize_jitter={self.resize_jitter}, '
                f'flip_ratio={self.flip_ratio}, rotate_range={self.rotate_range})')
