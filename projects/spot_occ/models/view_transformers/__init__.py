"""Image-to-voxel view transformers."""
from .lss_view_transformer import LSSViewTransformer

__all__ = ['LSSViewTransformer']
