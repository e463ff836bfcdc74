"""The sparse encoder's blocks: mmdet3d's ``SparseBasicBlock`` and ``make_sparse_convmodule``
built with this project's convolutions.

Glossary: V active voxels, C channels.

The convolutions are :mod:`..utils.sparse_conv`'s ``SubMConv3d`` / ``SparseConv3d``: spconv's
modules (same arguments, weights and state dict) whose CPU forward runs as a dense
channels-last ``conv3d`` when the grid is dense enough, which spconv's CPU kernels are several
times slower than. mmdet3d's builders take the class through ``conv_cfg`` / ``conv_type``.
"""
import spconv.pytorch as spconv
from mmdet3d.models.layers.sparse_block import SparseBasicBlock, make_sparse_convmodule

from ..utils import sparse_conv


def sparse_conv_bn_relu(in_channels: int,
                        out_channels: int,
                        kernel_size: int,
                        *,
                        conv_type: str = 'SubMConv3d',
                        stride=1,
                        padding=0,
                        indice_key=None,
                        eps: float = 1e-3) -> spconv.SparseSequential:
    """``conv -> BatchNorm1d -> ReLU`` (state dict keys ``0.*``, ``1.*``): mmdet3d's
    ``make_sparse_convmodule`` with the ``conv_type`` of :mod:`..utils.sparse_conv`.

    Args:
        in_channels (int): input channels.
        out_channels (int): output channels.
        kernel_size (int | Sequence[int]): kernel size.
        conv_type (str): ``'SubMConv3d'`` or ``'SparseConv3d'``. Defaults to ``'SubMConv3d'``.
        stride (int | Sequence[int]): Defaults to 1.
        padding (int | Sequence[int]): Defaults to 0.
        indice_key (str, optional): spconv key of the conv. Defaults to None.
        eps (float): BatchNorm epsilon. Defaults to 1e-3.
    """
    return make_sparse_convmodule(
        in_channels,
        out_channels,
        kernel_size,
        indice_key=indice_key,
        stride=stride,
        padding=padding,
        conv_type=getattr(sparse_conv, conv_type),
        norm_cfg=dict(type='BN1d', eps=eps))


class SparseResidualBlock(SparseBasicBlock):
    """Two 3x3x3 submanifold convolutions with an identity shortcut; keeps the active set.

    Differs from mmdet3d's ``SparseBasicBlock`` in: the convolutions are
    :class:`..utils.sparse_conv.SubMConv3d` (module docstring), BatchNorm takes ``eps``
    (1e-3, SparseOcc's), and state dicts of this block's earlier layout load: ``conv1.0`` /
    ``conv1.1`` / ``conv2.0`` / ``conv2.1`` (conv, BN inside two ``SparseSequential``) are read
    as ``conv1`` / ``bn1`` / ``conv2`` / ``bn2`` (trained demo checkpoints hold them). The
    numbers are the same: conv -> BN -> ReLU -> conv -> BN, + input, ReLU.

    Args:
        channels (int): C.
        indice_key (str): spconv key shared by the submanifold convs of one level.
        eps (float): BatchNorm epsilon. Defaults to 1e-3.
    """

    LEGACY_PREFIXES = {
        'conv1.0.': 'conv1.',
        'conv1.1.': 'bn1.',
        'conv2.0.': 'conv2.',
        'conv2.1.': 'bn2.'
    }

    def __init__(self, channels: int, indice_key: str, eps: float = 1e-3) -> None:
        super().__init__(
            channels,
            channels,
            indice_key=indice_key,
            conv_cfg=dict(type=sparse_conv.SubMConv3d),
            norm_cfg=dict(type='BN1d', eps=eps))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        for key in [k for k in state_dict if k.startswith(prefix)]:
            for old, new in self.LEGACY_PREFIXES.items():
                if key.startswith(prefix + old):
                    state_dict[prefix + new + key[len(prefix + old):]] = state_dict.pop(key)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
