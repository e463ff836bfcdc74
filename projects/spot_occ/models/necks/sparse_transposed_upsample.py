"""Thin module around :func:`transposed_upsample`.

Glossary: V_f fine voxels, C_in / C_out channels, S number of offsets in one parent voxel.
"""
import math
from typing import Sequence, Union

import torch
from torch import nn

from ..utils.sparse_voxels import SparseVoxels
from .sparse_voxel_ops import transposed_upsample


class SparseTransposedUpsample(nn.Module):
    """Transposed sparse convolution (kernel = stride) onto a given set of fine voxels.

    Unlike spconv's ``SparseConvTranspose3d`` it produces features only on the fine voxels
    asked for (the lateral's active set), so no children outside that set are created.

    Args:
        in_channels (int): C_in.
        out_channels (int): C_out.
        stride (int | Sequence[int]): upsampling factor per axis. Defaults to 2.
    """

    def __init__(self,
                 in_channels: int,
                 out_channels: int,
                 stride: Union[int, Sequence[int]] = 2) -> None:
        super().__init__()
        self.stride = (stride, ) * 3 if isinstance(stride, int) else tuple(stride)
        if len(self.stride) != 3:
            raise ValueError(f'sparse_transposed_upsample.py: stride must be 3 ints, got '
                             f'{stride}')
        num_offsets = math.prod(self.stride)
        self.weight = nn.Parameter(
            torch.randn(num_offsets, in_channels, out_channels) / math.sqrt(in_channels))
        self.bias = nn.Parameter(torch.zeros(out_channels))

    def forward(self, coarse: SparseVoxels, fine_coords: torch.Tensor) -> torch.Tensor:
        """(V_c, C_in) coarse features -> (V_f, C_out) features at ``fine_coords`` (V_f, 4)."""
        return transposed_upsample(coarse, fine_coords, self.weight, self.stride) + self.bias
