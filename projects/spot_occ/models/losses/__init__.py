"""Set criterion and point sampling of the SPOT head."""
from .mask_set_criterion import MaskSetCriterion

__all__ = ['MaskSetCriterion']
