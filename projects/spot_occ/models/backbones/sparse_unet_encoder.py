"""The down path (encoder) of the sparse U-Net over the active LSS voxels.

The paper's "U-Net-like sparse convolutional backbone" (sec. III, after SparseOcc) is two
registered modules: this encoder (down path: completion and stride-2 convs) and
``necks.SparseFeaturePyramid`` (up path: transposed convs with lateral skips from these
levels), which returns the decoder's levels and mask features.

Glossary: B batch, V_l active voxels of level l, C_l channels of level l, (X_l, Y_l, Z_l) its
grid. Level 0 is the LSS grid; each later level halves the grid with a stride-2 sparse conv.
"""
from typing import List, Sequence, Union

import spconv.pytorch as spconv
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule

from ..utils.sparse_voxels import SparseVoxels
from .sparse_residual_block import SparseResidualBlock, sparse_conv_bn_relu

IntOrTriple = Union[int, Sequence[int]]


@MODELS.register_module()
class SparseUNetEncoder(BaseModule):
    """Down path of the sparse U-Net (its up path is ``SparseFeaturePyramid``): four levels,
    fine to coarse. Submanifold residual blocks keep the active set, stride-1
    regular sparse convs complete it (grow it by one voxel in every direction), stride-2
    sparse convs go down one level.

    Level l: ``[stride-2 down conv (l > 0) | 1x1x1 projection (l = 0, in_channels !=
    channels[0])] -> num_blocks[l] residual blocks -> [completion conv if completion[l]]``.

    Args:
        in_channels (int): channels of the LSS voxels.
        channels (Sequence[int]): C_l per level.
        num_blocks (Sequence[int]): residual blocks per level.
        completion (Sequence[bool]): whether level l ends with a regular 3x3x3 conv.
        down_kernel_size (int | Sequence[int]): kernel of the down convs (per axis).
            Defaults to 3.
        down_stride (int | Sequence[int]): stride of the down convs. Defaults to 2.
        down_padding (int | Sequence[int]): padding of the down convs. Defaults to 1.
        norm_eps (float): BatchNorm epsilon. Defaults to 1e-3.
        init_cfg (dict, optional): initialisation config. Defaults to None.
    """

    def __init__(self,
                 *,
                 in_channels: int,
                 channels: Sequence[int],
                 num_blocks: Sequence[int],
                 completion: Sequence[bool],
                 down_kernel_size: IntOrTriple = 3,
                 down_stride: IntOrTriple = 2,
                 down_padding: IntOrTriple = 1,
                 norm_eps: float = 1e-3,
                 init_cfg: dict = None) -> None:
        super().__init__(init_cfg=init_cfg)
        if not len(channels) == len(num_blocks) == len(completion):
            raise ValueError('sparse_unet_encoder.py: channels, num_blocks and completion must '
                             f'have one entry per level, got {channels}, {num_blocks}, '
                             f'{completion}')
        self.in_channels = in_channels
        self.channels = tuple(channels)
        self.levels = spconv.SparseSequential()
        widths = (in_channels, ) + self.channels
        for level in range(len(self.channels)):
            down = dict(kernel_size=down_kernel_size, stride=down_stride, padding=down_padding)
            layers = self._level_layers(level, widths[level], widths[level + 1], num_blocks[level],
                                        completion[level], down, norm_eps)
            self.levels.add_module(f'level{level}', spconv.SparseSequential(*layers))

    @staticmethod
    def _level_layers(level: int, in_width: int, width: int, num_blocks: int, complete: bool,
                      down: dict, eps: float) -> list:
        """The layers of one level (see the class docstring)."""
        layers = []
        if level > 0:
            layers.append(
                sparse_conv_bn_relu(
                    in_width,
                    width,
                    down['kernel_size'],
                    conv_type='SparseConv3d',
                    stride=down['stride'],
                    padding=down['padding'],
                    eps=eps))
        elif in_width != width:  # a 1x1x1 projection of the LSS features
            layers.append(sparse_conv_bn_relu(in_width, width, 1, eps=eps))
        layers += [SparseResidualBlock(width, f'subm{level}', eps) for _ in range(num_blocks)]
        if complete:
            layers.append(
                sparse_conv_bn_relu(width, width, 3, conv_type='SparseConv3d', padding=1, eps=eps))
        return layers

    def forward(self, voxels: SparseVoxels) -> List[SparseVoxels]:
        """Encode.

        Args:
            voxels (SparseVoxels): (V_0, in_channels) active LSS voxels.

        Returns:
            list[SparseVoxels]: per level, FINE to coarse, (V_l, C_l) features.
        """
        if voxels.num_channels != self.in_channels:
            raise ValueError(f'sparse_unet_encoder.py: input voxels have {voxels.num_channels} '
                             f'channels, expected {self.in_channels}')
        x = voxels.to_spconv()
        outputs = []
        for level in self.levels:
            x = level(x)
            outputs.append(SparseVoxels.from_spconv(x))
        return outputs
