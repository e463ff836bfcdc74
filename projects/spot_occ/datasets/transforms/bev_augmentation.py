"""3D (BEV) data augmentation: random flips of the occupancy grid along x, y, z.

Glossary: (X, Y, Z) grid shape.
"""
from typing import Dict, Sequence

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from .geometry import flip_bda_matrix, flip_grid

GRID_KEYS = ('gt_occ', 'gt_mask_camera', 'gt_mask_lidar')  # (X, Y, Z) grids that flip


@TRANSFORMS.register_module()
class BEVAugmentation(BaseTransform):
    """Flip ``gt_occ`` (when present) and compose the flip into ``bda_matrix``.

    The images, ``lidar2img`` and the LiDAR points stay in the original lidar frame; only the
    grid moves, and ``bda_matrix`` (4, 4) records how lidar coords map onto it. With all
    ratios 0 the matrix stays the identity. The Occ3D masks ``gt_mask_camera`` /
    ``gt_mask_lidar`` flip with ``gt_occ``, and the ``ray_origins`` (K, 3), points of the grid
    frame, go through the flip so that they stay where they were in the grid.

    Args:
        point_cloud_range (Sequence[float]): ``[x0, y0, z0, x1, y1, z1]`` of the grid.
        flip_x_ratio (float): probability of a flip along x. Defaults to 0.
        flip_y_ratio (float): probability of a flip along y. Defaults to 0.
        flip_z_ratio (float): probability of a flip along z. Defaults to 0.
    """

    def __init__(self,
                 *,
                 point_cloud_range: Sequence[float],
                 flip_x_ratio: float = 0.,
                 flip_y_ratio: float = 0.,
                 flip_z_ratio: float = 0.) -> None:
        if len(point_cloud_range) != 6:
            raise ValueError(f'BEVAugmentation: point_cloud_range needs 6 values, got '
                             f'{point_cloud_range}')
        self.point_cloud_range = [float(v) for v in point_cloud_range]
        self.flip_ratios = (flip_x_ratio, flip_y_ratio, flip_z_ratio)

    def transform(self, results: Dict) -> Dict:
        flips = [bool(np.random.rand() < ratio) for ratio in self.flip_ratios]
        flip_matrix = flip_bda_matrix(flips, self.point_cloud_range)
        results['bda_matrix'] = (flip_matrix @ results['bda_matrix']).astype(np.float32)
        for key in GRID_KEYS:
            if key in results:
                results[key] = flip_grid(results[key], flips)
        if 'ray_origins' in results and any(flips):
            origins = np.asarray(results['ray_origins'], np.float64)  # (K, 3)
            flipped = origins @ flip_matrix[:3, :3].T + flip_matrix[:3, 3]
            results['ray_origins'] = flipped.astype(np.float32)
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(point_cloud_range={self.point_cloud_range}, '
                f'flip_ratios={self.flip_ratios})')
