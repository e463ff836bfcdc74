"""Data pipeline transforms of SPOT-Occ."""
from .bev_augmentation import BEVAugmentation
from .flat_images import FlatImages
from .image_augmentation import ImageAugmentation
from .load_depth_from_points import LoadDepthFromPoints
from .load_multi_view_images import LoadMultiViewImages
from .load_occupancy_gt import LoadOccupancyGT
from .pack_occ_inputs import PackOccInputs

__all__ = [
    'LoadMultiViewImages', 'ImageAugmentation', 'BEVAugmentation', 'LoadOccupancyGT',
    'LoadDepthFromPoints', 'PackOccInputs', 'FlatImages'
]
