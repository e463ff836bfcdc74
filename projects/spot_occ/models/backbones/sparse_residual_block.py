"""Submanifold residual block and small spconv helpers of the sparse encoder.

Glossary: V active voxels, C channels.
"""
import spconv.pytorch as spconv
from torch import nn

from ..utils import sparse_conv


def sparse_conv_bn_relu(conv: spconv.SparseModule,
                        channels: int,
                        eps: float = 1e-3) -> spconv.SparseSequential:
    """``conv -> BatchNorm1d -> ReLU`` over the features of a sparse tensor.

    Args:
        conv (spconv.SparseModule): a bias-free sparse convolution.
        channels (int): its output channels.
        eps (float): BatchNorm epsilon. Defaults to 1e-3.

    Returns:
        spconv.SparseSequential: the block.
    """
    return spconv.SparseSequential(conv, nn.BatchNorm1d(channels, eps=eps), nn.ReLU(inplace=True))


class SparseResidualBlock(spconv.SparseModule):
    """Two 3x3x3 submanifold convolutions with an identity shortcut; keeps the active set.

    Args:
        channels (int): C.
        indice_key (str): spconv key shared by the submanifold convs of one level.
        eps (float): BatchNorm epsilon. Defaults to 1e-3.
    """

    def __init__(self, channels: int, indice_key: str, eps: float = 1e-3) -> None:
        super().__init__()
        self.conv1 = sparse_conv_bn_relu(
            sparse_conv.SubMConv3d(
                channels, channels, 3, padding=1, bias=False, indice_key=indice_key), channels, eps)
        self.conv2 = spconv.SparseSequential(
            sparse_conv.SubMConv3d(
                channels, channels, 3, padding=1, bias=False, indice_key=indice_key),
            nn.BatchNorm1d(channels, eps=eps))

    def forward(self, x: spconv.SparseConvTensor) -> spconv.SparseConvTensor:
        """(V, C) features in, (V, C) features out on the same voxels."""
        out = self.conv2(self.conv1(x))
        return out.replace_feature(nn.functional.relu(out.features + x.features))
