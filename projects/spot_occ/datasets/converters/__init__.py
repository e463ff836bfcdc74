"""Builders of the info pkls read by the datasets (used by ``tools/create_data.py``)."""
from .nuscenes_occ_converter import convert_openoccupancy_infos, create_nuscenes_occ_infos
from .occ3d_converter import create_occ3d_infos
from .semantickitti_converter import create_semantickitti_infos

__all__ = [
    'create_nuscenes_occ_infos', 'convert_openoccupancy_infos', 'create_occ3d_infos',
    'create_semantickitti_infos'
]
