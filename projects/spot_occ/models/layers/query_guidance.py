"""Cross-attention guidance of matching queries by their previous predicted masks.

Glossary: B batch, L decoder queries, C channels, V_b active voxels of sample b on the mask
grid, G cells of a level's dense grid, M_b level cells where sample b's guidance is evaluated.

A query may attend a level cell when its previous mask logits ``m_v = e . f_v`` (mask
embedding ``e``, mask-grid voxel features ``f_v``) on the cell's active mask-grid voxels pass
the pooling rule; a cell without active mask-grid voxels is never allowed:

* ``'max'`` (SparseOcc, docs/design.md sec. 9): some voxel of the cell has ``sigmoid(m_v) >= 0.5``.
  Needs the full (L, V_b) logits after every layer and a max-pool per layer.
* ``'mean'`` (Mask2Former's rule, which downsamples the mask logits linearly, by bilinear
  interpolation, before the 0.5 threshold): the mean logit of the cell's voxels is ``>= 0``.
  The logit is linear in the features, so ``mean_v m_v = e . mean_v f_v``: the features are
  mean-pooled to each level once per forward and a layer scores only the M_b level cells,
  e.g. 8x fewer dot products for a 64x64x5 level under a 128x128x10 mask grid, and no pooling.

The masks come in the key-mask layout of :mod:`.level_memory`: with ``key_set='active_voxels'``
(SPOT) the rules are evaluated only at the level's active voxels (all that SPOT's selection can
see), with ``'all_cells'`` (dense baselines) at every cell; a key whose cell holds no mask-grid
voxel stays blocked. The levels are pooled finest first, each from the cell sums of the
previous one when its factor is a multiple of that level's (exact: floor division composes),
so only the finest level reads every mask-grid voxel.
"""
from typing import List, Optional

import torch

from ..utils.sparse_voxels import from_linear
from .level_memory import LevelMemory, MaskFeatureGrid
from .mask_pooling import level_cell_index, pool_masks_to_level, pooling_factor

GUIDANCE_POOLINGS = ('max', 'mean')


class PredictedMaskGuidance:
    """Per-level key masks of the matching queries, built once per forward.

    Args:
        pooling (str): ``'max'`` or ``'mean'`` (module docstring).
        grid (MaskFeatureGrid): the mask-feature voxels the masks are predicted on.
        memories (list[LevelMemory]): the decoder levels.
        key_set (str): the cross-attention's keys, ``'active_voxels'`` or ``'all_cells'``
            (:meth:`LevelMemory.key_cells`). Defaults to ``'all_cells'``.
    """

    def __init__(self,
                 pooling: str,
                 grid: MaskFeatureGrid,
                 memories: List[LevelMemory],
                 key_set: str = 'all_cells') -> None:
        if pooling not in GUIDANCE_POOLINGS:
            raise ValueError(f'query_guidance.py: pooling must be one of {GUIDANCE_POOLINGS}, '
                             f'got {pooling!r}')
        self.pooling = pooling
        self.memories = memories
        self.key_set = key_set
        self.key_cells = [[memory.key_cells(b, key_set) for b in range(memory.batch_size)]
                          for memory in memories]  # [level][sample] (N_b,) or None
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
                    ]))  # [level][sample] -> (key positions or None, mean features)

    @property
    def needs_masks(self) -> bool:
        """Whether the masks are made from the full mask logits (else the mask embeddings)."""
        return self.pooling == 'max'

    def _mean_pool(self, coords: torch.Tensor, feats: torch.Tensor, grid_shape,
                   batch_idx: int) -> list:
        """Per level: the positions among the sample's N_b keys of the M_b keys whose cells hold
        mask-grid voxels (None when they all do) and their (M_b, C) mean features."""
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
            key_cells = self.key_cells[i][batch_idx]
            eval_cells = torch.arange(memory.num_cells, device=counts.device) \
                if key_cells is None else key_cells  # (N_b,)
            has_voxels = counts[eval_cells] > 0
            rows = None
            if not bool(has_voxels.all()):
                rows = torch.nonzero(has_voxels, as_tuple=True)[0]
                eval_cells = eval_cells[rows]
            pooled[i] = (rows, sums[eval_cells] / counts[eval_cells, None])
            source = (torch.stack(from_linear(occupied, memory.spatial_shape), 1), sums[occupied],
                      counts[occupied], tuple(memory.spatial_shape), factor)
        return pooled

    @torch.no_grad()
    def key_mask(self, level: int, embed: torch.Tensor,
                 masks: Optional[List[torch.Tensor]]) -> List[torch.Tensor]:
        """B (L, N_b) bool key masks of one level, ``True`` = may attend (layout of
        :mod:`.level_memory`).

        Args:
            level (int): the level index.
            embed (torch.Tensor): (B, L, C) mask embeddings of the previous prediction set.
            masks (list[torch.Tensor], optional): B (L, V_b) mask logits of that set; needed
                by ``'max'`` only.
        """
        memory = self.memories[level]
        out = []
        for b in range(memory.batch_size):
            if self.pooling == 'max':
                if masks is None:
                    raise ValueError("query_guidance.py: 'max' pooling needs the mask logits")
                allowed = pool_masks_to_level(masks[b] >= 0, self._voxel_cells[level][b],
                                              memory.num_cells)  # (L, G)
                cells = self.key_cells[level][b]
                out.append(allowed if cells is None else allowed[:, cells])
                continue
            rows, pooled = self._pooled[level][b]
            allowed = embed[b] @ pooled.t() >= 0  # (L, M_b)
            if rows is not None:  # keys whose cell holds no mask-grid voxel: never allowed
                allowed = allowed.new_zeros(allowed.shape[0],
                                            memory.num_keys(b, self.key_set)).index_copy_(
                                                1, rows, allowed)
            out.append(allowed)
        return out
