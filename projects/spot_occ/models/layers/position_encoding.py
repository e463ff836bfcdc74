"""3D sine position encoding of voxel centres (keys of the SPOT decoder).

Glossary: V voxels, F features per axis (``num_feats``), (X, Y, Z) the dense grid shape.
"""
import math
from typing import Sequence

import torch


def sine_position_encoding_3d(coords: torch.Tensor,
                              spatial_shape: Sequence[int],
                              num_feats: int = 64,
                              temperature: float = 10000.0) -> torch.Tensor:
    """Sine/cosine encoding of voxel centres, ``num_feats`` features per axis, concatenated.

    Each axis coordinate is normalised to ``(index + 0.5) / size * 2 pi`` (so the encoding is
    the same for a given metric location whatever the active set), then encoded as in
    DETR: interleaved ``sin`` / ``cos`` at ``num_feats / 2`` geometric frequencies.

    Args:
        coords (torch.Tensor): (V, 3) integer voxel indices ``[x, y, z]``.
        spatial_shape (Sequence[int]): ``(X, Y, Z)``.
        num_feats (int): features per axis, even. Defaults to 64.
        temperature (float): frequency base. Defaults to 10000.

    Returns:
        torch.Tensor: (V, 3 * num_feats) float32, axis order x, y, z.
    """
    if coords.dim() != 2 or coords.shape[1] != 3:
        raise ValueError(f'position_encoding.py: coords must be (V, 3), got {tuple(coords.shape)}')
    if num_feats % 2:
        raise ValueError(f'position_encoding.py: num_feats must be even, got {num_feats}')
    sizes = coords.new_tensor(list(spatial_shape), dtype=torch.float32)  # (3,)
    normed = (coords.float() + 0.5) / sizes * (2 * math.pi)  # (V, 3)
    dim_t = torch.arange(num_feats, dtype=torch.float32, device=coords.device)
    dim_t = temperature**(2 * torch.div(dim_t, 2, rounding_mode='floor') / num_feats)  # (F,)
    phase = normed[:, :, None] / dim_t  # (V, 3, F)
    enc = torch.stack((phase[..., 0::2].sin(), phase[..., 1::2].cos()), dim=3)  # (V, 3, F/2, 2)
    return enc.flatten(1)  # (V, 3 * F)


def grid_coords(spatial_shape: Sequence[int], device=None) -> torch.Tensor:
    """(X * Y * Z, 3) long indices of every cell of a grid, in C (x-major) order."""
    axes = [torch.arange(int(s), device=device) for s in spatial_shape]
    return torch.stack(torch.meshgrid(*axes, indexing='ij'), dim=-1).reshape(-1, 3)
