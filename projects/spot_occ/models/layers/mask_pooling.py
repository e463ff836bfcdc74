"""Binary masks moved between grids: max-pooling onto a decoder level.

Glossary: R mask rows (queries or GT objects), V active voxels of the source grid,
G = X * Y * Z cells of the target level, L prediction layers, Q queries.
A source cell ``i`` lies in level cell ``i // f`` per axis, with one integer factor ``f``
taken from x (``X_src // X_level`` when that fits, else the power of two ``2^k`` of ``k``
stride-2 halvings) and checked on every axis (``ceil(size_src / f) == size_level``): the
stride-2 sparse-conv hierarchy, e.g. z 10 -> 5 -> 3 -> 2 (f = 2, 4, 8) or Occ3D's LSS x 100 ->
50 -> 25 -> 13 (f = 2, 4, 8).
"""
import math
from typing import Sequence

import torch

from ..utils.sparse_voxels import linear_index


def pooling_factor(src_shape: Sequence[int], level_shape: Sequence[int]) -> int:
    """Integer factor from ``src_shape`` down to ``level_shape`` (see module docstring)."""
    ratio = int(src_shape[0]) / int(level_shape[0])
    for factor in (int(ratio), 2**max(0, round(math.log2(ratio)))):
        if factor >= 1 and all(-(-int(s) // factor) == int(t)
                               for s, t in zip(src_shape, level_shape)):
            return factor
    raise ValueError(f'mask_pooling.py: grid {tuple(src_shape)} does not pool to '
                     f'{tuple(level_shape)} by one integer factor per axis')


def level_cell_index(coords: torch.Tensor, src_shape: Sequence[int],
                     level_shape: Sequence[int]) -> torch.Tensor:
    """(V,) flat level-cell index of (V, 3) long source voxel indices."""
    factor = pooling_factor(src_shape, level_shape)
    return linear_index(torch.div(coords, factor, rounding_mode='floor'), tuple(level_shape))


def pool_masks_to_level(masks: torch.Tensor, cell_index: torch.Tensor,
                        num_cells: int) -> torch.Tensor:
    """Max-pool binary masks on active voxels onto level cells.

    Args:
        masks (torch.Tensor): (R, V) bool.
        cell_index (torch.Tensor): (V,) long level cell of each voxel.
        num_cells (int): G.

    Returns:
        torch.Tensor: (R, G) bool, ``True`` where some voxel of the cell is ``True``.
    """
    pooled = masks.new_zeros(masks.shape[0], num_cells, dtype=torch.uint8)
    index = cell_index[None].expand(masks.shape[0], -1)
    return pooled.scatter_reduce_(1, index, masks.to(torch.uint8), 'amax').bool()
