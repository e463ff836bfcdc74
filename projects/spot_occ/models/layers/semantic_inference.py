"""Semantic occupancy from query classes and sparse mask logits, chunked at GT resolution.

Glossary: Q queries, K classes (empty included; K + 1 logits with "no object" last), V active
voxels of the mask grid (X, Y, Z), f the upsampling factor, s output x-rows per chunk.

Per class c: ``score_c = sum_q softmax(cls_q)[c] * sigmoid(up(mask_q))`` and the label is
``argmax_c``. ``up`` is the activity-normalised trilinear upsampling of
:mod:`.sparse_trilinear` (before the sigmoid); output voxels with activity < ``min_activity``
are empty (class 0). Output x-slabs are processed one at a time: the x axis is interpolated by
x is interpolated by hand at input y, z, then y and z by ``F.interpolate(bilinear)``
(together exactly the trilinear interpolation), so Q x (fX, fY, fZ) floats never exist at
once (peak ~ 2 * Q * s * fY * fZ floats).
"""
from typing import Sequence

import torch
import torch.nn.functional as F

from .sparse_trilinear import linear_taps


def _dense_rows(mask_logits: torch.Tensor, coords: torch.Tensor, x_low: int, x_high: int,
                spatial_shape: Sequence[int]):
    """Zero-filled dense logits (Q, n, Y, Z) and activity (n, Y, Z) of input x in [low, high]."""
    _, size_y, size_z = spatial_shape
    num_rows = x_high - x_low + 1
    keep = (coords[:, 0] >= x_low) & (coords[:, 0] <= x_high)
    sub = coords[keep]
    flat = ((sub[:, 0] - x_low) * size_y + sub[:, 1]) * size_z + sub[:, 2]
    logits = mask_logits.new_zeros(mask_logits.shape[0], num_rows * size_y * size_z)
    logits[:, flat] = mask_logits[:, keep]
    activity = mask_logits.new_zeros(num_rows * size_y * size_z)
    activity[flat] = 1.0
    return (logits.view(-1, num_rows, size_y, size_z), activity.view(num_rows, size_y, size_z))


def _upsample_slab(grid: torch.Tensor, x_out: torch.Tensor, x_low: int, size_x: int,
                   factor: int) -> torch.Tensor:
    """(R, n, Y, Z) -> (R, s, fY, fZ): linear in x by hand (at input y, z), then bilinear."""
    low, high, upper = linear_taps((x_out.float() + 0.5) / factor - 0.5, size_x)
    upper = upper.to(grid.dtype)[None, :, None, None]
    mixed = torch.lerp(grid[:, low - x_low], grid[:, high - x_low], upper)  # (R, s, Y, Z)
    rows, slab = mixed.shape[:2]
    mixed = F.interpolate(
        mixed.reshape(1, rows * slab, *mixed.shape[2:]),
        scale_factor=factor,
        mode='bilinear',
        align_corners=False)
    return mixed.view(rows, slab, *mixed.shape[2:])


@torch.no_grad()
def semantic_from_sparse_masks(cls_logits: torch.Tensor,
                               mask_logits: torch.Tensor,
                               coords: torch.Tensor,
                               spatial_shape: Sequence[int],
                               factor: int,
                               chunk_size: int = 32768,
                               min_activity: float = 0.5) -> torch.Tensor:
    """Labels at ``factor`` times the mask-grid resolution.

    Args:
        cls_logits (torch.Tensor): (Q, K + 1).
        mask_logits (torch.Tensor): (Q, V) on the active voxels.
        coords (torch.Tensor): (V, 3) long mask-grid indices.
        spatial_shape (Sequence[int]): mask grid ``(X, Y, Z)``.
        factor (int): f.
        chunk_size (int): output voxels per slab (at least one x-row). Defaults to 32768.
        min_activity (float): below it a voxel is empty. Defaults to 0.5.

    Returns:
        torch.Tensor: (fX, fY, fZ) uint8 labels.
    """
    size_x, size_y, size_z = (int(s) for s in spatial_shape)
    out_shape = (size_x * factor, size_y * factor, size_z * factor)
    labels = torch.zeros(out_shape, dtype=torch.uint8, device=mask_logits.device)
    probs = cls_logits.softmax(-1)[:, :-1]  # (Q, K)
    slab = max(1, chunk_size // (out_shape[1] * out_shape[2]))
    for start in range(0, out_shape[0], slab):
        x_out = torch.arange(start, min(start + slab, out_shape[0]), device=labels.device)
        low, _, _ = linear_taps((x_out[:1].float() + 0.5) / factor - 0.5, size_x)
        _, high, _ = linear_taps((x_out[-1:].float() + 0.5) / factor - 0.5, size_x)
        x_low, x_high = int(low), int(high)
        logits, activity = _dense_rows(mask_logits, coords, x_low, x_high, spatial_shape)
        logits = _upsample_slab(logits, x_out, x_low, size_x, factor)  # (Q, s, fY, fZ)
        activity = _upsample_slab(activity[None], x_out, x_low, size_x, factor)[0]
        keep = activity >= min_activity  # (s, fY, fZ)
        masks = logits.div_(activity.clamp(min=min_activity)).sigmoid_()  # in place
        scores = torch.einsum('qk,qsyz->syzk', probs, masks)  # (s, fY, fZ, K)
        labels[x_out[0]:x_out[-1] + 1] = torch.where(keep, scores.argmax(-1), 0).to(torch.uint8)
    return labels
