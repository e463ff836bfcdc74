from .sparse_voxels import SparseVoxels

__all__ = ['SparseVoxels']
