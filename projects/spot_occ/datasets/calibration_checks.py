"""Checks of camera calibration matrices read from files (pure numpy).

Each check raises ``ValueError`` naming the matrix (e.g. ``'CAM_FRONT cam_intrinsic'``) and what
is wrong with it; the caller adds the file and the sample (see :class:`.io.CorruptFileError`).
Every check returns the matrix, so a reader can chain ``check_rigid(as_matrix(...), name)``.
"""
from typing import Sequence, Tuple

import numpy as np

# A rotation stored in float32, or printed to 7 digits as in KITTI calib.txt, is orthonormal
# to about 1e-6; 1e-3 admits any such rounding and still rejects a scale or shear.
RIGID_TOLERANCE = 1e-3
# Above 1 / sqrt(eps) inverting a matrix loses more than half of the float64 digits.
MAX_CONDITION = 1 / np.sqrt(np.finfo(np.float64).eps)


def as_matrix(value, name: str, shapes: Sequence[Tuple[int, ...]]) -> np.ndarray:
    """``value`` as a finite float64 array of one of ``shapes``.

    Args:
        value: what the file holds (array, nested lists).
        name (str): the matrix, for the message.
        shapes (Sequence[tuple[int, ...]]): the accepted shapes, e.g. ``((3, 3), (4, 4))``.

    Returns:
        np.ndarray: the float64 array.
    """
    try:
        matrix = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f'{name} is not a numeric matrix ({err})') from None
    if matrix.shape not in [tuple(shape) for shape in shapes]:
        raise ValueError(f'{name} has shape {matrix.shape}, expected one of '
                         f'{[tuple(shape) for shape in shapes]}')
    if not np.isfinite(matrix).all():
        raise ValueError(f'{name} holds NaN or inf')
    return matrix


def check_intrinsics(matrix: np.ndarray, name: str) -> np.ndarray:
    """Check that the (3, 3) part of a camera matrix is a usable intrinsic matrix.

    Args:
        matrix (np.ndarray): (3, 3), (3, 4) or (4, 4) finite float array (K, P = K [R | t], or
            K padded to 4x4); its top-left (3, 3) block is checked.
        name (str): the matrix, for the message.

    Returns:
        np.ndarray: ``matrix`` unchanged.
    """
    intrinsics = matrix[:3, :3]
    focal_x, focal_y = intrinsics[0, 0], intrinsics[1, 1]
    if not (focal_x > 0 and focal_y > 0):
        raise ValueError(f'{name}: focal lengths fx={focal_x:.6g}, fy={focal_y:.6g} must be '
                         f'positive')
    condition = np.linalg.cond(intrinsics)
    if not condition < MAX_CONDITION:
        raise ValueError(f'{name}: the 3x3 intrinsics are singular (condition number '
                         f'{condition:.3g})')
    return matrix


def check_rigid(matrix: np.ndarray, name: str) -> np.ndarray:
    """Check that a transform is rigid: a proper rotation, and ``[0, 0, 0, 1]`` below.

    Args:
        matrix (np.ndarray): (3, 3) rotation, (3, 4) ``[R | t]`` or (4, 4) homogeneous transform,
            finite float.
        name (str): the matrix, for the message.

    Returns:
        np.ndarray: ``matrix`` unchanged.
    """
    rotation = matrix[:3, :3]
    determinant = np.linalg.det(rotation)
    if not abs(determinant - 1) < RIGID_TOLERANCE:
        raise ValueError(f'{name}: rotation determinant is {determinant:.6g}, expected 1 (not a '
                         f'rigid transform)')
    deviation = np.abs(rotation @ rotation.T - np.eye(3)).max()
    if not deviation < RIGID_TOLERANCE:
        raise ValueError(f'{name}: rotation is not orthonormal (max |R R^T - I| = '
                         f'{deviation:.3g})')
    if matrix.shape[0] == 4 and not np.allclose(matrix[3], [0., 0., 0., 1.], atol=RIGID_TOLERANCE):
        raise ValueError(f'{name}: last row is {matrix[3].tolist()}, expected [0, 0, 0, 1]')
    return matrix
