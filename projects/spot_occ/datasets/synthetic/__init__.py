"""Procedural synthetic driving world: scenes, sensors and writers in the real data formats.

``generate_scene(seed, index, dataset='nuscenes' | 'kitti', grid_size, img_size)`` builds a
street in metres, voxelises it at any grid, renders the (scaled) real camera rig and a spinning
LiDAR by ray casting; ``write_nuscenes_scene`` / ``write_kitti_scene`` store it in the
nuScenes-Occupancy and SemanticKITTI layouts (REFERENCE section 6).
"""
from .calibration import Camera, kitti_cameras, nuscenes_cameras
from .kinds import KITTI_PROFILE, NUSCENES_PROFILE, DatasetProfile, get_profile
from .primitives import Box, Cylinder, Ellipsoid, GridSpec, voxelize
from .raycast import RayHits, cast_rays
from .sensors import pixel_rays, render_cameras, simulate_lidar
from .world import SyntheticScene, generate_scene

__all__ = [
    'Box', 'Camera', 'Cylinder', 'DatasetProfile', 'Ellipsoid', 'GridSpec', 'KITTI_PROFILE',
    'NUSCENES_PROFILE', 'RayHits', 'SyntheticScene', 'cast_rays', 'generate_scene', 'get_profile',
    'kitti_cameras', 'nuscenes_cameras', 'pixel_rays', 'render_cameras', 'simulate_lidar',
    'voxelize'
]
