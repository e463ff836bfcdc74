"""Sparse 3D backbones."""
from .sparse_unet_encoder import SparseUNetEncoder

__all__ = ['SparseUNetEncoder']
