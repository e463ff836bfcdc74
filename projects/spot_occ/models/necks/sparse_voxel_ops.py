"""Pure functions on sparse voxel sets used by the sparse feature pyramid.

Glossary: V_q query voxels, V_k key voxels, V_c coarse voxels, V_f fine voxels,
C_in / C_out channels, S = s_x * s_y * s_z upsampling offsets, (X, Y, Z) grid shape.
"""
from typing import Sequence, Tuple

import torch

from ..utils.sparse_voxels import SparseVoxels, linear_index


def lookup_voxels(query_coords: torch.Tensor, key_coords: torch.Tensor,
                  spatial_shape: Sequence[int]) -> Tuple[torch.Tensor, torch.Tensor]:
    """Find each query voxel among the key voxels (sort + binary search, no dense grid).

    Args:
        query_coords (torch.Tensor): (V_q, 4) ``[b, x, y, z]``.
        key_coords (torch.Tensor): (V_k, 4) unique ``[b, x, y, z]``.
        spatial_shape (Sequence[int]): (X, Y, Z) shared by both.

    Returns:
        tuple[torch.Tensor, torch.Tensor]: (V_q,) row of the match in ``key_coords`` (0 where
        not found) and (V_q,) bool found mask.
    """
    shape = (-1, *spatial_shape)  # ids ((b * X + x) * Y + y) * Z + z; B is not needed
    query_ids = linear_index(query_coords, shape)
    key_ids = linear_index(key_coords, shape)
    if key_ids.numel() == 0:
        zeros = torch.zeros_like(query_ids)
        return zeros, zeros.bool()
    sorted_ids, order = torch.sort(key_ids)
    position = torch.searchsorted(sorted_ids, query_ids).clamp(max=sorted_ids.numel() - 1)
    found = sorted_ids[position] == query_ids
    return torch.where(found, order[position], torch.zeros_like(position)), found


def transposed_upsample(coarse: SparseVoxels, fine_coords: torch.Tensor, weight: torch.Tensor,
                        stride: Sequence[int]) -> torch.Tensor:
    """A transposed sparse conv with kernel = stride, evaluated only at given fine voxels.

    ``out[v] = coarse[v // stride] @ weight[offset(v % stride)]``: every fine voxel reads its
    parent coarse voxel through the weight of its position inside the parent.

    Args:
        coarse (SparseVoxels): (V_c, C_in) coarse voxels.
        fine_coords (torch.Tensor): (V_f, 4) ``[b, x, y, z]`` fine voxels to evaluate.
        weight (torch.Tensor): (S, C_in, C_out) one matrix per offset.
        stride (Sequence[int]): (s_x, s_y, s_z).

    Returns:
        torch.Tensor: (V_f, C_out).

    Raises:
        ValueError: when a fine voxel's parent is not among the coarse voxels.
    """
    strides = fine_coords.new_tensor([1, *stride])  # (4,)
    parents, found = lookup_voxels(fine_coords // strides, coarse.coords, coarse.spatial_shape)
    if not bool(found.all()):
        raise ValueError(f'sparse_voxel_ops.py: {int((~found).sum())} fine voxels have no '
                         'active parent voxel at the coarser level')
    remainder = (fine_coords % strides).long()  # (V_f, 4)
    offsets = linear_index(remainder[:, 1:], stride)  # (V_f,) position inside the parent
    num_offsets, in_channels, out_channels = weight.shape
    # every parent through every offset's matrix as one GEMM, (V_c, S * C_out), then each fine
    # voxel picks its (parent, offset) row: no per-offset loop and no copies of the output
    children = coarse.feats @ weight.permute(1, 0, 2).reshape(in_channels, -1)
    return children.view(-1, out_channels).index_select(0, parents * num_offsets + offsets)


def child_voxels(coarse_coords: torch.Tensor, stride: Sequence[int],
                 fine_shape: Sequence[int]) -> torch.Tensor:
    """Every child of every coarse voxel that lies inside the fine grid.

    A coarse voxel ``c`` has the ``S`` children ``c * stride + offset``, ``offset`` in
    ``[0, stride)`` per axis; children outside ``fine_shape`` are dropped (a fine axis may be
    shorter than ``stride`` times the coarse one). Distinct parents have distinct children, so
    the rows are unique.

    Args:
        coarse_coords (torch.Tensor): (V_c, 4) unique ``[b, x, y, z]``.
        stride (Sequence[int]): (s_x, s_y, s_z).
        fine_shape (Sequence[int]): (X, Y, Z) of the fine grid.

    Returns:
        torch.Tensor: (V_f, 4) ``[b, x, y, z]`` in the dtype of ``coarse_coords``, parent-major.
    """
    offsets = torch.stack(
        torch.meshgrid(
            *[torch.arange(int(s), device=coarse_coords.device) for s in stride], indexing='ij'),
        -1).view(-1, 3)  # (S, 3)
    strides = coarse_coords.new_tensor([int(s) for s in stride])
    xyz = coarse_coords[:, None, 1:] * strides + offsets.to(coarse_coords.dtype)  # (V_c, S, 3)
    batch = coarse_coords[:, None, :1].expand(-1, offsets.shape[0], 1)  # (V_c, S, 1)
    children = torch.cat((batch, xyz), -1).view(-1, 4)  # (V_c * S, 4)
    inside = (children[:, 1:] < children.new_tensor([int(s) for s in fine_shape])).all(1)
    return children[inside]
