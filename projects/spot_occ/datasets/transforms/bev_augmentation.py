"""3D (BEV) data augmentation: random flips of the occupancy grid along x, y, z.

Glossary: (X, Y, Z) grid shape.
"""
from typing import Dict, Sequence

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from .geometry import flip_bda_matrix, flip_grid


@TRANSFORMS.register_module()
class BEVAugmentation(BaseTransform):
    """Flip ``gt_occ`` (when present) and compose the flip into ``bda_matrix``.

    The images, ``lidar2img`` and the LiDAR points stay in the original lidar frame; only the
    grid moves, and ``bda_matrix`` (4, 4) records how lidar coords map onto it. With all
    ratios 0 the matrix stays the identity.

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
        if 'gt_occ' in results:
            results['gt_occ'] = flip_grid(results['gt_occ'], flips)
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(point_cloud_range={self.point_cloud_range}, '
                f'flip_ratios={self.flip_ratios})')
