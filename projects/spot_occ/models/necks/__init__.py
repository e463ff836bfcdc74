"""Necks: the sparse feature pyramid."""
from .sparse_feature_pyramid import SparseFeaturePyramid

__all__ = ['SparseFeaturePyramid']
