"""Cross-attention guidance of matching queries by their previous predicted masks.

Glossary: B batch, L decoder queries, C channels, V_b active voxels of sample b on the mask
grid, G cells of a level's dense grid, M_b level cells where sample b's guidance is evaluated.

A query may attend a level cell when its previous mask logits ``m_v = e . f_v`` (mask
embedding ``e``, mask-grid voxel features ``f_v``) on the cell's active mask-grid voxels pass
the pooling rule; a cell without active mask-grid voxels is never allowed:

* ``'max'`` (SparseOcc, REFERENCE sec. 9): some voxel of the cell has ``sigmoid(m_v) >= 0.5``.
  Needs the full (L, V_b) logits after every layer and a max-pool per layer.
* ``'mean'`` (Mask2Former's rule, which downsamples the mask logits linearly, by bilinear
  interpolation, before the 0.5 threshold): the mean logit of the cell's voxels is ``>= 0``.
  The logit is linear in the features, so ``mean_v m_v = e . mean_v f_v``: the features are
  mean-pooled to each level once per forward and a layer scores only the M_b level cells,
  e.g. 8x fewer dot products for a 64x64x5 level under a 128x128x10 mask grid, and no pooling.

With ``active_cells_only`` the mean rule is evaluated only at the level's active voxels (all
that SPOT's selection can see); other cells stay blocked. The levels are pooled finest first,
each from the cell sums of the previous one when its factor is a multiple of that level's
(exact: floor division composes), so only the finest level reads every mask-grid voxel.
"""
from typing import List, Optional

import torch

from ..utils.sparse_voxels import from_linear
from .level_memory import LevelMemory, MaskFeatureGrid
from .mask_pooling import level_cell_index, pool_masks_to_level, pooling_factor

GUIDANCE_POOLINGS = ('max', 'mean')


class PredictedMaskGuidance:
    """Per-level key masks of the matching queries, built once per forward.

    Two layouts: :meth:`key_mask` over a level's dense cells (B, L, G) and :meth:`row_masks`
    over its active voxels, B (L, N_b) in the rows of the level's :class:`LevelMemory` (what
    SPOT's selection reads). With ``active_cells_only`` the ``'mean'`` rule is evaluated only
    at the active voxels and the row layout needs no dense intermediate.

    Args:
        pooling (str): ``'max'`` or ``'mean'`` (module docstring).
        grid (MaskFeatureGrid): the mask-feature voxels the masks are predicted on.
        memories (list[LevelMemory]): the decoder levels.
        active_cells_only (bool): evaluate ``'mean'`` only at each level's active voxels.
            Defaults to False.
    """

    def __init__(self,
                 pooling: str,
                 grid: MaskFeatureGrid,
                 memories: List[LevelMemory],
                 active_cells_only: bool = False) -> None:
        if pooling not in GUIDANCE_POOLINGS:
            raise ValueError(f'query_guidance.py: pooling must be one of {GUIDANCE_POOLINGS}, '
                             f'got {pooling!r}')
        self.pooling = pooling
        self.memories = memories
        self.active_cells_only = active_cells_only
        self._voxel_cells = self._pooled = None
        with torch.no_grad():
            if pooling == 'max':  # per level, per sample: the level cell of every mask voxel
                self._voxel_cells = [[
                    level_cell_index(grid.coords[grid.rows(b)], grid.spatial_shape,
                                     memory.spatial_shape) for b in range(grid.batch_size)
                ] for memory in memories]
            else:
                self._pooled = list(
                    zip(*[
                        self._mean_pool(grid.coords[grid.rows(b)], grid.feats[grid.rows(b)],
                                        grid.spatial_shape, b) for b in range(grid.batch_size)
                    ]))  # [level][sample] -> (cells, rows or None, mean features)

    @property
    def needs_masks(self) -> bool:
        """Whether the masks are made from the full mask logits (else the mask embeddings)."""
        return self.pooling == 'max'

    def _mean_pool(self, coords: torch.Tensor, feats: torch.Tensor, grid_shape,
                   batch_idx: int) -> list:
        """Per level: the (M_b,) cells holding mask-grid voxels of one sample where the rule is
        evaluated, their positions among the sample's level rows (``active_cells_only``; None
        when they are all of them) and their (M_b, C) mean features."""
        voxels = (coords, feats, feats.new_ones(feats.shape[0]), tuple(grid_shape), 1)
        source, pooled = voxels, [None] * len(self.memories)
        for i in sorted(range(len(self.memories)), key=lambda i: -self.memories[i].num_cells):
            memory = self.memories[i]
            factor = pooling_factor(grid_shape, memory.spatial_shape)
            src_coords, src_sums, src_counts, src_shape, _ = (
                source if factor % source[4] == 0 else voxels)
            cells = level_cell_index(src_coords, src_shape, memory.spatial_shape)
            sums = feats.new_zeros(memory.num_cells, feats.shape[1]).index_add_(0, cells, src_sums)
            counts = feats.new_zeros(memory.num_cells).index_add_(0, cells, src_counts)
            occupied = torch.nonzero(counts, as_tuple=True)[0]
            rows = None
            if self.active_cells_only:
                eval_cells = memory.cell_index()[memory.rows(batch_idx)]
                has_voxels = counts[eval_cells] > 0
                if not bool(has_voxels.all()):
                    rows = torch.nonzero(has_voxels, as_tuple=True)[0]
                    eval_cells = eval_cells[rows]
            else:
                eval_cells = occupied
            pooled[i] = (eval_cells, rows, sums[eval_cells] / counts[eval_cells, None])
            source = (torch.stack(from_linear(occupied, memory.spatial_shape), 1), sums[occupied],
                      counts[occupied], tuple(memory.spatial_shape), factor)
        return pooled

    @torch.no_grad()
    def key_mask(self, level: int, embed: torch.Tensor,
                 masks: Optional[List[torch.Tensor]]) -> torch.Tensor:
        """(B, L, G) bool key mask of one level over its dense cells, ``True`` = may attend.

        Args:
            level (int): the level index.
            embed (torch.Tensor): (B, L, C) mask embeddings of the previous prediction set.
            masks (list[torch.Tensor], optional): B (L, V_b) mask logits of that set; needed
                by ``'max'`` only.
        """
        num_cells = self.memories[level].num_cells
        if self.pooling == 'max':
            if masks is None:
                raise ValueError("query_guidance.py: 'max' pooling needs the mask logits")
            return torch.stack([
                pool_masks_to_level(mask >= 0, cells, num_cells)
                for mask, cells in zip(masks, self._voxel_cells[level])
            ])
        allowed = embed.new_zeros(*embed.shape[:2], num_cells, dtype=torch.bool)
        for b, (cells, _, pooled) in enumerate(self._pooled[level]):
            allowed[b].index_copy_(1, cells, embed[b] @ pooled.t() >= 0)
        return allowed

    @torch.no_grad()
    def row_masks(self, level: int, embed: torch.Tensor,
                  masks: Optional[List[torch.Tensor]]) -> List[torch.Tensor]:
        """B (L, N_b) bool key masks over the level's active voxels (arguments as
        :meth:`key_mask`)."""
        memory = self.memories[level]
        if self.pooling == 'max' or not self.active_cells_only:
            dense, cells = self.key_mask(level, embed, masks), memory.cell_index()
            return [dense[b][:, cells[memory.rows(b)]] for b in range(memory.batch_size)]
        out = []
        for b, (_, rows, pooled) in enumerate(self._pooled[level]):
            allowed = embed[b] @ pooled.t() >= 0  # (L, M_b)
            if rows is not None:  # some active voxels hold no mask-grid voxel: never allowed
                num_rows = memory.offsets[b + 1] - memory.offsets[b]
                allowed = allowed.new_zeros(allowed.shape[0],
                                            num_rows).index_copy_(1, rows, allowed)
            out.append(allowed)
        return out
