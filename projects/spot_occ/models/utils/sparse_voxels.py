"""The sparse voxel container passed between the view transformer, the sparse encoder, the
feature pyramid and the head.

Glossary: B batch, V active voxels (all samples of the batch together), C channels,
(X, Y, Z) the dense grid shape of the level.
"""
from dataclasses import dataclass
from typing import Tuple

import torch


@dataclass
class SparseVoxels:
    """Active voxels of one grid level for a whole batch.

    Args:
        coords (torch.Tensor): (V, 4) int32 rows ``[batch_idx, x, y, z]``. spconv is fed these
            rows as they are, with ``spatial_shape = (X, Y, Z)``.
        feats (torch.Tensor): (V, C) features of those voxels.
        spatial_shape (tuple[int, int, int]): dense grid shape ``(X, Y, Z)``.
        batch_size (int): B.
    """

    coords: torch.Tensor
    feats: torch.Tensor
    spatial_shape: Tuple[int, int, int]
    batch_size: int

    def __post_init__(self) -> None:
        if self.coords.dim() != 2 or self.coords.shape[1] != 4:
            raise ValueError(f'coords must be (V, 4), got {tuple(self.coords.shape)}')
        if self.feats.shape[0] != self.coords.shape[0]:
            raise ValueError(f'coords has {self.coords.shape[0]} rows but feats has '
                             f'{self.feats.shape[0]}')
        self.spatial_shape = tuple(int(s) for s in self.spatial_shape)

    @property
    def num_channels(self) -> int:
        return self.feats.shape[1]

    def batch_mask(self, batch_idx: int) -> torch.Tensor:
        """(V,) bool: the voxels that belong to sample ``batch_idx``."""
        return self.coords[:, 0] == batch_idx

    def to_dense(self) -> torch.Tensor:
        """(B, C, X, Y, Z) dense zero-filled grid. For tests and the dense baseline only."""
        x_size, y_size, z_size = self.spatial_shape
        dense = self.feats.new_zeros(self.batch_size, x_size, y_size, z_size, self.num_channels)
        b, x, y, z = self.coords.long().unbind(1)
        dense[b, x, y, z] = self.feats
        return dense.permute(0, 4, 1, 2, 3).contiguous()
