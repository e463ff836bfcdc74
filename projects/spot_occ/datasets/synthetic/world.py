"""One synthetic driving scene: street primitives -> labelled grid -> camera images + LiDAR.

Everything is deterministic in ``(seed, index)``. The grid and images can have any size: the
scene is planned in metres, voxelised at the requested grid and rendered at the requested
image size with the real (scaled) calibration.

Glossary: N cameras, (H, W) image size, (X, Y, Z) grid shape, P LiDAR points.
"""
import dataclasses
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

from ..class_names import IGNORE_INDEX
from .calibration import Camera, kitti_cameras, nuscenes_cameras, nuscenes_lidar2ego
from .kinds import DatasetProfile, get_profile
from .objects import Placer, barriers_and_fences, sign_and_lights, thing_primitives
from .primitives import GridSpec, voxelize
from .raycast import cast_rays
from .sensors import lidar_directions, render_cameras, simulate_lidar, solid_mask
from .street import (BUILDING_SHELL, StreetFrame, building_primitives, ground_primitives,
                     sample_layout, traffic_island, vegetation_primitives)


@dataclass
class SyntheticScene:
    """A generated scene with its sensor data, all in the lidar (= occupancy grid) frame.

    Args:
        profile (DatasetProfile): dataset classes and geometry.
        grid (GridSpec): the occupancy grid.
        labels (np.ndarray): (X, Y, Z) uint8 GT, 0 empty, 255 label noise (ignored).
        clean_labels (np.ndarray): (X, Y, Z) uint8 the world without label noise; the sensors
            see this one.
        seen (np.ndarray): (X, Y, Z) bool, voxels entered by at least one camera or LiDAR ray
            (including the profile's aggregated sweeps).
        cameras (list[Camera]): N cameras (calibration scaled to the image size).
        images (np.ndarray): (N, H, W, 3) uint8 RGB.
        depths (np.ndarray): (N, H, W) float32 rendered depth, 0 where a ray hit nothing.
        points (np.ndarray): (P, 5) nuScenes / (P, 4) KITTI float32 LiDAR points.
        lidar2ego (np.ndarray): (4, 4) lidar -> ego.
        seed (int): base seed.
        index (int): scene index under that seed.
    """

    profile: DatasetProfile
    grid: GridSpec
    labels: np.ndarray
    clean_labels: np.ndarray
    seen: np.ndarray
    cameras: List[Camera]
    images: np.ndarray
    depths: np.ndarray
    points: np.ndarray
    lidar2ego: np.ndarray
    seed: int
    index: int

    @property
    def token(self) -> str:
        """32-hex sample token, unique per (dataset, seed, index)."""
        value = (hash_int(self.profile.name) * 1_000_003 + self.seed) * 1_000_033 + self.index
        return f'{value % (1 << 128):032x}'


def hash_int(text: str) -> int:
    """A stable (process independent) integer hash of a string."""
    value = 0
    for char in text.encode():
        value = (value * 131 + char) % (1 << 61)
    return value


def street_primitives(rng: np.random.Generator,
                      profile: DatasetProfile,
                      building_shell: float = BUILDING_SHELL) -> Tuple[List, StreetFrame]:
    """All primitives of one street in paint order (ground first, people last), and its frame."""
    frame = StreetFrame(profile.forward_yaw + rng.uniform(-0.15, 0.15), profile.ground_z)
    s_range = profile.street_s_range
    layout = sample_layout(rng, s_range)
    placer = Placer()
    prims = ground_primitives(layout, frame)
    prims += traffic_island(layout, frame, rng, s_range)
    buildings, gaps = building_primitives(layout, frame, rng, building_shell)
    prims += buildings
    prims += vegetation_primitives(layout, frame, rng, gaps, rng.uniform(*s_range))
    prims += barriers_and_fences(frame, layout, rng, placer, profile)
    prims += sign_and_lights(frame, layout, rng, placer, s_range)
    wide = (s_range[0] - 30.0, s_range[1] + 30.0)
    prims += thing_primitives(frame, layout, rng, placer, profile, wide)
    return prims, frame


def aggregate_seen(labels: np.ndarray, grid: GridSpec, profile: DatasetProfile, frame: StreetFrame,
                   num_azimuth: int, seen: np.ndarray) -> None:
    """Mark the voxels seen by ``profile.aggregate_sweeps`` LiDAR sweeps along the street.

    The sweeps stand at the sensor height every few metres ahead of the ego (s = 0 .. 50 m)
    on its lane, like the future scans SemanticKITTI aggregates its labels from.
    """
    if profile.aggregate_sweeps == 0:
        return
    dirs, _ = lidar_directions(profile.lidar_num_beams, profile.lidar_elevation_deg, num_azimuth)
    poses = [[*frame.xy(s, 0.0), 0.0]
             for s in np.linspace(0.0, 50.0, profile.aggregate_sweeps + 1)[1:]]
    origins = np.repeat(np.asarray(poses), dirs.shape[0], axis=0)  # (sweeps * R, 3)
    cast_rays(solid_mask(labels), grid, origins, np.tile(dirs, (len(poses), 1)), seen=seen)


def add_label_noise(labels: np.ndarray, rng: np.random.Generator, fraction: float) -> np.ndarray:
    """Mark ``fraction`` of the occupied voxels, and as many free voxels touching them, 255.

    Real nuScenes-Occupancy holds noise voxels (label 0 on disk) on and around surfaces.
    """
    out = labels.copy()
    occupied = np.flatnonzero(labels)
    count = int(round(fraction * occupied.size))
    out.reshape(-1)[rng.choice(occupied, count, replace=False)] = IGNORE_INDEX
    above = np.zeros_like(labels, dtype=bool)
    above[:, :, 1:] = (labels[:, :, :-1] != 0) & (labels[:, :, 1:] == 0)
    free = np.flatnonzero(above)
    out.reshape(-1)[rng.choice(free, min(count, free.size), replace=False)] = IGNORE_INDEX
    return out


def scaled_profile(profile: DatasetProfile, range_scale: float) -> DatasetProfile:
    """``profile`` with its x / y range and street interval scaled about the LiDAR by
    ``range_scale`` (> 0)."""
    if not range_scale > 0:
        raise ValueError(f'synthetic/world.py: range_scale must be > 0, got {range_scale}')
    if range_scale == 1.0:
        return profile
    x0, y0, z0, x1, y1, z1 = profile.point_cloud_range
    scaled = (x0 * range_scale, y0 * range_scale, z0, x1 * range_scale, y1 * range_scale, z1)
    s_range = tuple(s * range_scale for s in profile.street_s_range)
    return dataclasses.replace(profile, point_cloud_range=scaled, street_s_range=s_range)


def generate_scene(seed: int,
                   index: int = 0,
                   dataset: str = 'nuscenes',
                   grid_size: Optional[Tuple[int, int, int]] = None,
                   img_size: Optional[Tuple[int, int]] = None,
                   num_azimuth: int = 1024,
                   noise_fraction: float = 0.002,
                   range_scale: float = 1.0,
                   building_shell: float = BUILDING_SHELL) -> SyntheticScene:
    """Generate one scene.

    Args:
        seed (int): base seed; with ``index`` it fixes everything.
        index (int): scene index. Defaults to 0.
        dataset (str): ``'nuscenes'`` or ``'kitti'``. Defaults to ``'nuscenes'``.
        grid_size (tuple[int, int, int], optional): (X, Y, Z). Defaults to the profile's.
        img_size (tuple[int, int], optional): (H, W). Defaults to the profile's.
        num_azimuth (int): LiDAR azimuth steps. Defaults to 1024.
        noise_fraction (float): fraction of occupied voxels turned into label noise.
            Defaults to 0.002.
        range_scale (float): scales the profile's x / y range about the LiDAR, and with it the
            along-street interval of the guaranteed objects (z stays). Defaults to 1.0.
        building_shell (float): wall and roof thickness (m) of the hollow buildings.
            Defaults to ``BUILDING_SHELL`` (0.5).

    Returns:
        SyntheticScene: the scene.
    """
    profile = scaled_profile(get_profile(dataset), range_scale)
    grid = GridSpec(profile.point_cloud_range, tuple(grid_size or profile.default_grid_size))
    img_size = tuple(img_size or profile.default_img_size)
    rng = np.random.default_rng([seed, index, hash_int(dataset)])
    prims, frame = street_primitives(rng, profile, building_shell)
    clean = voxelize(prims, grid, profile.kind_ids)
    labels = add_label_noise(clean, rng, noise_fraction)
    if profile.name == 'nuscenes':
        cameras, lidar2ego = nuscenes_cameras(img_size), nuscenes_lidar2ego()
    else:
        cameras, lidar2ego = kitti_cameras(img_size), np.eye(4)
    seen = np.zeros(labels.size, bool)
    colors = profile.class_colors()
    images, depths, _ = render_cameras(clean, grid, [cam.lidar2img for cam in cameras], img_size,
                                       colors, seen)
    points = simulate_lidar(clean, grid, profile, num_azimuth, rng, seen)
    aggregate_seen(clean, grid, profile, frame, num_azimuth // 4, seen)
    if not solid_mask(clean).any():
        raise RuntimeError('synthetic/world.py: generated an empty scene')
    return SyntheticScene(
        profile=profile,
        grid=grid,
        labels=labels,
        clean_labels=clean,
        seen=seen.reshape(grid.shape),
        cameras=cameras,
        images=images,
        depths=depths,
        points=points,
        lidar2ego=lidar2ego,
        seed=seed,
        index=index)
