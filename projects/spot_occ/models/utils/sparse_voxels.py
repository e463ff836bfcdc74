"""The sparse voxel container passed between the view transformer, the sparse encoder, the
feature pyramid and the head, and the one home of voxel index maths.

Glossary: B batch, V active voxels (all samples of the batch together), C channels,
(X, Y, Z) the dense grid shape of the level, G = X * Y * Z cells.

Linear ids are C order, x-major: ``(x * Y + y) * Z + z`` within a grid and
``((b * X + x) * Y + y) * Z + z`` with the sample first (:func:`linear_index` over the shape
``(B, X, Y, Z)``); :func:`from_linear` inverts them. spconv is fed ``[b, x, y, z]`` rows as
they are, with ``spatial_shape = (X, Y, Z)`` (:meth:`SparseVoxels.to_spconv`).
"""
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple, Union

import torch

Coords = Union[torch.Tensor, Sequence[torch.Tensor]]


def linear_index(coords: Coords, shape: Sequence[int]) -> torch.Tensor:
    """C-order linear index of voxel indices: ``(x * Y + y) * Z + z`` for ``shape = (X, Y, Z)``.

    The first axis's size is never read (it bounds nothing), so ``[b, x, y, z]`` rows take
    ``(B, X, Y, Z)`` or any first entry.

    Args:
        coords (torch.Tensor | Sequence[torch.Tensor]): (..., n) indices, or n per-axis index
            tensors that broadcast against each other (no stacked copy is made).
        shape (Sequence[int]): n axis sizes.

    Returns:
        torch.Tensor: (...) long linear ids (the broadcast shape for per-axis tensors).
    """
    axes = coords.unbind(-1) if isinstance(coords, torch.Tensor) else coords
    if len(axes) != len(shape):
        raise ValueError(f'sparse_voxels.py: {len(axes)} index axes for a shape {tuple(shape)}')
    index = axes[0].long()
    for axis, size in zip(axes[1:], shape[1:]):
        index = index * int(size) + axis
    return index


def from_linear(index: torch.Tensor, shape: Sequence[int]) -> Tuple[torch.Tensor, ...]:
    """Per-axis indices of C-order linear ids, the inverse of :func:`linear_index`.

    Args:
        index (torch.Tensor): (...) long ids.
        shape (Sequence[int]): n axis sizes (the first one is not read).

    Returns:
        tuple[torch.Tensor, ...]: n tensors (...) long, one per axis.
    """
    axes = []
    for size in reversed(shape[1:]):
        axes.append(index % int(size))
        index = index // int(size)
    axes.append(index)
    return tuple(reversed(axes))


@dataclass
class SparseVoxels:
    """Active voxels of one grid level for a whole batch.

    Args:
        coords (torch.Tensor): (V, 4) int32 rows ``[batch_idx, x, y, z]``.
        feats (torch.Tensor): (V, C) features of those voxels.
        spatial_shape (tuple[int, int, int]): dense grid shape ``(X, Y, Z)``.
        batch_size (int): B.
    """

    coords: torch.Tensor
    feats: torch.Tensor
    spatial_shape: Tuple[int, int, int]
    batch_size: int

    def __post_init__(self) -> None:
        if self.coords.dim() != 2 or self.coords.shape[1] != 4:
            raise ValueError(f'coords must be (V, 4), got {tuple(self.coords.shape)}')
        if self.feats.shape[0] != self.coords.shape[0]:
            raise ValueError(f'coords has {self.coords.shape[0]} rows but feats has '
                             f'{self.feats.shape[0]}')
        self.spatial_shape = tuple(int(s) for s in self.spatial_shape)

    @property
    def num_channels(self) -> int:
        return self.feats.shape[1]

    def batch_mask(self, batch_idx: int) -> torch.Tensor:
        """(V,) bool: the voxels that belong to sample ``batch_idx``."""
        return self.coords[:, 0] == batch_idx

    def linear_ids(self) -> torch.Tensor:
        """(V,) long ids ``((b * X + x) * Y + y) * Z + z`` of the voxels."""
        return linear_index(self.coords, (self.batch_size, *self.spatial_shape))

    def to_dense(self) -> torch.Tensor:
        """(B, C, X, Y, Z) dense zero-filled grid. For tests and the dense baseline only."""
        x_size, y_size, z_size = self.spatial_shape
        dense = self.feats.new_zeros(self.batch_size, x_size, y_size, z_size, self.num_channels)
        b, x, y, z = self.coords.long().unbind(1)
        dense[b, x, y, z] = self.feats
        return dense.permute(0, 4, 1, 2, 3).contiguous()

    def to_spconv(self):
        """These voxels as a ``spconv.pytorch.SparseConvTensor`` (spconv imported here, so that
        this module imports without it)."""
        import spconv.pytorch as spconv
        return spconv.SparseConvTensor(self.feats, self.coords.int(), list(self.spatial_shape),
                                       self.batch_size)

    @classmethod
    def from_spconv(cls, tensor) -> 'SparseVoxels':
        """The inverse of :meth:`to_spconv`."""
        return cls(tensor.indices, tensor.features, tuple(tensor.spatial_shape), tensor.batch_size)

    @classmethod
    def random(cls,
               shape: Sequence[int],
               fraction: Union[float, int],
               channels: int,
               generator: Optional[torch.Generator] = None,
               device: Union[str, torch.device] = 'cpu',
               batch_size: int = 1) -> 'SparseVoxels':
        """Distinct random active voxels with standard-normal features (tests, benchmarks).

        Per sample a random permutation of the G cells (``torch.randperm``) is cut to
        ``max(1, int(fraction * G))`` cells, or to ``fraction`` cells when it is an int; then
        the (V, C) features are drawn for the whole batch. Everything is drawn on the CPU from
        ``generator`` and moved to ``device``, so a seed gives the same voxels on every device.

        Args:
            shape (Sequence[int]): ``(X, Y, Z)``.
            fraction (float | int): share of active cells per sample, or (int) their number.
            channels (int): C.
            generator (torch.Generator, optional): CPU generator. Defaults to the global one.
            device (str | torch.device): Defaults to ``'cpu'``.
            batch_size (int): B. Defaults to 1.

        Returns:
            SparseVoxels: coords ``[b, x, y, z]`` int32, sample-major.
        """
        shape = tuple(int(s) for s in shape)
        num_cells = shape[0] * shape[1] * shape[2]
        count = fraction if isinstance(fraction, int) else max(1, int(fraction * num_cells))
        rows = []
        for b in range(batch_size):
            cells = torch.randperm(num_cells, generator=generator)[:count]
            xyz = torch.stack(from_linear(cells, shape), 1)  # (V_b, 3)
            rows.append(torch.cat((torch.full_like(xyz[:, :1], b), xyz), 1))
        coords = torch.cat(rows).int()  # (V, 4)
        feats = torch.randn(coords.shape[0], channels, generator=generator)
        return cls(coords.to(device), feats.to(device), shape, batch_size)
