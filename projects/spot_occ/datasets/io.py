"""Readers and writers of the on-disk occupancy formats (numpy only, no mmdet3d needed).

Formats (REFERENCE section 6):

- nuScenes-Occupancy ``.npy``: (R, 4) rows ``[z, y, x, label]`` of occupied voxels, or the
  velocity variant (R, 7) ``[z, y, x, vx, vy, vz, label]``. Label 0 is noise (ignored).
- SemanticKITTI ``.label``: uint16 raw ids, one per voxel, C order over ``[x, y, z]``;
  ``.invalid`` (and ``.bin``/``.occluded``): bit-packed uint8, most significant bit first.
- KITTI ``calib.txt``: lines ``KEY: v0 v1 ...`` (P2 3x4 intrinsics, Tr 3x4 velodyne -> cam).

Every dense grid returned here is uint8 indexed ``[x, y, z]`` with 0 = empty, 255 = ignored.
Glossary: R rows of a sparse file, (X, Y, Z) the dense grid shape.
"""
import json
import os
import os.path as osp
import pickle
import tempfile
from typing import Callable, Dict, Mapping, Sequence, Tuple

import numpy as np

from .class_names import IGNORE_INDEX, KITTI_LEARNING_MAP, KITTI_LEARNING_MAP_INV

NUSCENES_OCC_SIZE = (512, 512, 40)
KITTI_OCC_SIZE = (256, 256, 32)


def _require_file(path: str) -> None:
    if not osp.isfile(path):
        raise FileNotFoundError(f'{path}: file not found')


def _atomic_write(path: str, write: Callable) -> None:
    """Write through ``write(file)`` into a temporary file, then rename it onto ``path``."""
    out_dir = osp.dirname(osp.abspath(path))
    os.makedirs(out_dir, exist_ok=True)
    fd, tmp_path = tempfile.mkstemp(dir=out_dir, prefix='.tmp_', suffix=osp.basename(path))
    try:
        with os.fdopen(fd, 'wb') as file:
            write(file)
        os.replace(tmp_path, path)
    except BaseException:
        if osp.exists(tmp_path):
            os.remove(tmp_path)
        raise


def write_json(path: str, content) -> None:
    """Write ``content`` as indented JSON, atomically: serialised first, then a temporary file
    renamed onto ``path`` (a failure never leaves a half-written or clobbered file)."""
    text = json.dumps(content, indent=2).encode()
    _atomic_write(path, lambda file: file.write(text))


def pack_bits(mask: np.ndarray) -> np.ndarray:
    """Pack a boolean array (flattened in C order) into uint8, most significant bit first.

    Args:
        mask (np.ndarray): boolean array of any shape; its size must be a multiple of 8.

    Returns:
        np.ndarray: (mask.size // 8,) uint8.
    """
    flat = np.asarray(mask, dtype=bool).reshape(-1)
    if flat.size % 8:
        raise ValueError(f'pack_bits: size {flat.size} is not a multiple of 8')
    return np.packbits(flat, bitorder='big')


def unpack_bits(packed: np.ndarray, num_bits: int) -> np.ndarray:
    """Inverse of :func:`pack_bits`: (num_bits / 8,) uint8 -> (num_bits,) bool, MSB first."""
    packed = np.asarray(packed, dtype=np.uint8).reshape(-1)
    if packed.size * 8 != num_bits:
        raise ValueError(f'unpack_bits: {packed.size} bytes hold {packed.size * 8} bits, '
                         f'expected {num_bits}')
    return np.unpackbits(packed, bitorder='big').astype(bool)


def majority_vote(voxel_ids: np.ndarray, labels: np.ndarray,
                  num_labels: int) -> Tuple[np.ndarray, np.ndarray]:
    """The most frequent label of every voxel hit by several rows.

    Ties go to the smallest label (so a tie with noise label 0 makes the voxel ignored).

    Args:
        voxel_ids (np.ndarray): (R,) int64 flat voxel index of every row.
        labels (np.ndarray): (R,) int64 label of every row, in ``[0, num_labels)``.
        num_labels (int): number of distinct labels.

    Returns:
        tuple[np.ndarray, np.ndarray]: the distinct voxel ids (U,) and their labels (U,).
    """
    keys, counts = np.unique(voxel_ids * num_labels + labels, return_counts=True)
    key_voxels, key_labels = keys // num_labels, keys % num_labels
    # Sort by voxel, then count descending, then label ascending; keep the first per voxel.
    order = np.lexsort((key_labels, -counts, key_voxels))
    key_voxels, key_labels = key_voxels[order], key_labels[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = key_voxels[1:] != key_voxels[:-1]
    return key_voxels[first], key_labels[first]


def _integer_columns(rows: np.ndarray, path: str) -> np.ndarray:
    """(R, 4) int64 ``[z, y, x, label]`` of a 4- or 7-column occupancy array."""
    if rows.ndim != 2 or rows.shape[1] not in (4, 7):
        raise ValueError(f'{path}: expected an (N, 4) [z, y, x, label] or (N, 7) '
                         f'[z, y, x, vx, vy, vz, label] array, got shape {rows.shape}')
    columns = rows[:, [0, 1, 2, rows.shape[1] - 1]]
    if columns.dtype.kind not in 'biuf':
        raise ValueError(f'{path}: array dtype {rows.dtype} is not numeric')
    if np.issubdtype(columns.dtype, np.floating):
        if not np.all(np.isfinite(columns)) or np.any(columns != np.round(columns)):
            raise ValueError(f'{path}: voxel indices and labels must be integers')
    return columns.astype(np.int64)


def load_nuscenes_occupancy(path: str,
                            grid_size: Sequence[int] = NUSCENES_OCC_SIZE,
                            num_classes: int = 17) -> np.ndarray:
    """Read a nuScenes-Occupancy ``.npy`` into a dense grid.

    Label 0 (noise) becomes 255, voxels not listed are 0 (empty); when several rows hit one
    voxel the majority label wins (ties: the smallest label, see :func:`majority_vote`).

    Args:
        path (str): the ``.npy`` file of (R, 4) ``[z, y, x, label]`` or (R, 7) rows.
        grid_size (Sequence[int]): ``(X, Y, Z)``. Defaults to (512, 512, 40).
        num_classes (int): classes including empty; labels must be in
            ``[0, num_classes)``. Defaults to 17.

    Returns:
        np.ndarray: (X, Y, Z) uint8.
    """
    _require_file(path)
    try:
        rows = np.load(path, allow_pickle=False)
    except ValueError as err:
        raise ValueError(f'{path}: not a readable .npy array ({err})') from err
    zyxl = _integer_columns(rows, path)  # (R, 4)
    size_x, size_y, size_z = (int(s) for s in grid_size)
    x, y, z, label = zyxl[:, 2], zyxl[:, 1], zyxl[:, 0], zyxl[:, 3]
    for name, idx, size in (('x', x, size_x), ('y', y, size_y), ('z', z, size_z)):
        if idx.size and (idx.min() < 0 or idx.max() >= size):
            raise ValueError(f'{path}: {name} index range [{idx.min()}, {idx.max()}] is outside '
                             f'the grid [0, {size})')
    if label.size and (label.min() < 0 or label.max() >= num_classes):
        raise ValueError(f'{path}: label range [{label.min()}, {label.max()}] is outside the '
                         f'class map [0, {num_classes})')
    voxel_ids = (x * size_y + y) * size_z + z  # (R,) flat C-order index over [x, y, z]
    if np.unique(voxel_ids).size != voxel_ids.size:
        voxel_ids, label = majority_vote(voxel_ids, label, num_classes)
    label = np.where(label == 0, IGNORE_INDEX, label).astype(np.uint8)
    grid = np.zeros(size_x * size_y * size_z, dtype=np.uint8)
    grid[voxel_ids] = label
    return grid.reshape(size_x, size_y, size_z)


def write_nuscenes_occupancy(path: str, grid: np.ndarray) -> None:
    """Write a dense grid as nuScenes-Occupancy (R, 4) int64 ``[z, y, x, label]`` rows.

    Rows only for non-empty voxels; 255 (ignored) is written as the noise label 0, so
    :func:`load_nuscenes_occupancy` reads the same grid back. The write is atomic.

    Args:
        path (str): output ``.npy`` path (parent directories are created).
        grid (np.ndarray): (X, Y, Z) integer grid with values in {0..254, 255}.
    """
    grid = np.asarray(grid)
    if grid.ndim != 3 or not np.issubdtype(grid.dtype, np.integer):
        raise ValueError(f'{path}: expected a 3D integer grid, got {grid.dtype} {grid.shape}')
    x, y, z = np.nonzero(grid)
    label = grid[x, y, z].astype(np.int64)
    label[label == IGNORE_INDEX] = 0
    rows = np.stack([z, y, x, label], axis=1).astype(np.int64)  # (R, 4)
    _atomic_write(path, lambda file: np.save(file, rows))


def _lookup_table(mapping: Mapping[int, int], size: int) -> Tuple[np.ndarray, np.ndarray]:
    """Dense lookup table and its validity mask for an int -> int mapping."""
    table = np.zeros(size, dtype=np.int64)
    valid = np.zeros(size, dtype=bool)
    for key, value in mapping.items():
        table[key] = value
        valid[key] = True
    return table, valid


def _read_exact(path: str, dtype: np.dtype, count: int, what: str) -> np.ndarray:
    _require_file(path)
    data = np.fromfile(path, dtype=dtype)
    if data.size != count:
        raise ValueError(f'{path}: {what} holds {data.size} values of {np.dtype(dtype).name}, '
                         f'expected {count} ({"truncated" if data.size < count else "over-long"})')
    return data


def load_semantickitti_voxels(label_path: str,
                              invalid_path: str = None,
                              learning_map: Mapping[int, int] = KITTI_LEARNING_MAP,
                              grid_size: Sequence[int] = KITTI_OCC_SIZE) -> np.ndarray:
    """Read SemanticKITTI SSC voxel labels into a dense train-id grid.

    Raw ids go through ``learning_map``; raw ids mapping to 0 other than raw 0 itself become
    255, and so do the voxels flagged in ``invalid_path``.

    Args:
        label_path (str): ``NNNNNN.label``, uint16 raw ids, C order over ``[x, y, z]``.
        invalid_path (str, optional): ``NNNNNN.invalid``, bit-packed MSB first.
            Defaults to None (no invalid mask).
        learning_map (Mapping[int, int]): raw id -> train id. Defaults to the standard map.
        grid_size (Sequence[int]): ``(X, Y, Z)``. Defaults to (256, 256, 32).

    Returns:
        np.ndarray: (X, Y, Z) uint8.
    """
    grid_size = tuple(int(s) for s in grid_size)
    num_voxels = int(np.prod(grid_size))
    raw = _read_exact(label_path, np.uint16, num_voxels, 'label file')
    # one lookup: raw id -> train id, ignored raw ids -> 255, ids not in the map -> -1
    table = np.full(1 << 16, -1, dtype=np.int16)
    for raw_id, train_id in learning_map.items():
        if not 0 <= train_id <= IGNORE_INDEX:
            raise ValueError(f'{label_path}: learning map sends {raw_id} to {train_id}, '
                             f'outside [0, {IGNORE_INDEX}]')
        table[raw_id] = IGNORE_INDEX if train_id == 0 and raw_id != 0 else train_id
    labels = table[raw]  # (X * Y * Z,) int16
    unknown = labels < 0
    if unknown.any():
        bad = np.unique(raw[unknown])[:10].tolist()
        raise ValueError(f'{label_path}: raw ids {bad} are not in the learning map')
    labels = labels.astype(np.uint8)
    if invalid_path is not None:
        packed = _read_exact(invalid_path, np.uint8, num_voxels // 8, 'invalid file')
        labels[unpack_bits(packed, num_voxels)] = IGNORE_INDEX
    return labels.reshape(grid_size)


def write_semantickitti_prediction(path: str,
                                   grid: np.ndarray,
                                   learning_map_inv: Mapping[int,
                                                             int] = KITTI_LEARNING_MAP_INV) -> None:
    """Write a train-id grid as a SemanticKITTI submission ``.label`` (uint16 raw ids).

    The file is written to a temporary name and renamed, so a crash never leaves a partial
    prediction; an existing file is overwritten.

    Args:
        path (str): output path, e.g. ``sequences/11/predictions/000000.label``.
        grid (np.ndarray): (X, Y, Z) integer train ids, all in ``learning_map_inv``.
        learning_map_inv (Mapping[int, int]): train id -> raw id.
    """
    grid = np.asarray(grid)
    if grid.ndim != 3 or not np.issubdtype(grid.dtype, np.integer):
        raise ValueError(f'{path}: expected a 3D integer grid, got {grid.dtype} {grid.shape}')
    table, known = _lookup_table(learning_map_inv, 1 << 16)
    flat = grid.reshape(-1).astype(np.int64)
    if flat.size and (flat.min() < 0 or flat.max() >= table.size or not known[flat].all()):
        bad = [v for v in np.unique(flat).tolist() if not 0 <= v < table.size or not known[v]]
        raise ValueError(f'{path}: train ids {bad[:10]} are not in learning_map_inv')
    raw = table[flat].astype(np.uint16)
    _atomic_write(path, lambda file: file.write(raw.tobytes()))


def read_kitti_calib(path: str, keys: Sequence[str] = ('P2', 'Tr')) -> Dict[str, np.ndarray]:
    """Read a KITTI ``calib.txt``.

    Args:
        path (str): the file, lines ``KEY: 12 floats``.
        keys (Sequence[str]): keys that must be present. Defaults to ('P2', 'Tr').

    Returns:
        dict[str, np.ndarray]: every key of the file as a (4, 4) float64 matrix (the 3x4 matrix
        with ``[0, 0, 0, 1]`` appended).
    """
    _require_file(path)
    calib = {}
    with open(path) as file:
        for line_no, line in enumerate(file, 1):
            if not line.strip():
                continue
            key, sep, values = line.partition(':')
            try:
                numbers = [float(v) for v in values.split()]
            except ValueError as err:
                raise ValueError(f'{path}:{line_no}: non-numeric value ({err})') from err
            if not sep or len(numbers) != 12:
                raise ValueError(f'{path}:{line_no}: expected "KEY: 12 numbers", got {line!r}')
            calib[key.strip()] = np.vstack([np.reshape(numbers, (3, 4)), [0., 0., 0., 1.]])
    for key in keys:
        if key not in calib:
            raise ValueError(f'{path}: calibration key {key!r} is missing')
    return calib


def load_points(path: str, num_features: int) -> np.ndarray:
    """Read a LiDAR ``.bin`` of float32 points.

    Args:
        path (str): the file.
        num_features (int): values per point (nuScenes 5, KITTI 4).

    Returns:
        np.ndarray: (P, num_features) float32; columns 0..2 are x, y, z in the lidar frame.
    """
    _require_file(path)
    data = np.fromfile(path, dtype=np.float32)
    if data.size % num_features:
        raise ValueError(f'{path}: {data.size} float32 values is not a multiple of '
                         f'num_features={num_features}')
    return data.reshape(-1, num_features)


def load_v2_info_cameras(path: str, index: int = 0) -> Dict[str, np.ndarray]:
    """Camera matrices of one sample of an mmdet3d v2 info pkl (``data_list[index]['images']``).

    Args:
        path (str): the info pkl.
        index (int): the sample. Defaults to 0.

    Returns:
        dict: ``cam2img`` (N, 4, 4) padded intrinsics, ``cam2lidar`` (N, 4, 4) =
        inv(``lidar2cam``), ``names`` list of the N camera names, ``sample`` the info dict.
    """
    _require_file(path)
    with open(path, 'rb') as f:
        infos = pickle.load(f)
    try:
        sample = infos['data_list'][index]
        cameras = sample['images']
    except (KeyError, IndexError, TypeError) as error:
        raise ValueError(f'{path}: no data_list[{index}]["images"] ({error!r})') from None
    cam2img = np.tile(np.eye(4), (len(cameras), 1, 1))
    cam2lidar = []
    for n, (name, cam) in enumerate(cameras.items()):
        if 'cam2img' not in cam or 'lidar2cam' not in cam:
            raise ValueError(f'{path}: camera {name} lacks cam2img or lidar2cam')
        cam2img[n, :3, :3] = np.asarray(cam['cam2img'])[:3, :3]
        cam2lidar.append(np.linalg.inv(np.asarray(cam['lidar2cam'], dtype=np.float64)))
    return dict(cam2img=cam2img, cam2lidar=np.stack(cam2lidar), names=list(cameras), sample=sample)
