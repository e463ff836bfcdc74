"""SparseOcc-style dense (masked) cross-attention, the baseline SPOT replaces (docs/design.md
sec. 9).

Glossary: B batch, Q queries, G = X * Y * Z cells of the level's dense grid, C channels.
"""
from typing import Optional, Sequence

import torch
from mmdet3d.registry import MODELS
from torch import nn

from .level_memory import LevelMemory
from .position_encoding import grid_coords, sine_position_encoding_3d
from .prototype_attention import unblock_empty_rows


def densify_memory(memory: LevelMemory) -> torch.Tensor:
    """(B, G, C) zero-filled dense level features with the level embedding on every cell."""
    dense = memory.feats.new_zeros(memory.batch_size, memory.num_cells, memory.feats.shape[1])
    dense += memory.level_embed
    batch = memory.batch_index()
    dense[batch, memory.cell_index()] = memory.feats
    return dense


@MODELS.register_module()
class MaskedCrossAttention(nn.Module):
    """Multi-head attention from queries to EVERY cell of the level's dense grid.

    Active voxels carry their features, empty cells zeros; all cells carry the level embedding
    and the sine position encoding (keys = features + position, values = features). With a
    key mask (from the previous predicted masks: ``'masked'`` baseline) blocked cells get
    ``-inf``; fully blocked rows are unblocked. Without one it is plain dense attention.
    Output: ``q + Dropout(MHA(q + query_pos, k, v))``.

    Args:
        embed_dims (int): C. Defaults to 192.
        num_heads (int): heads. Defaults to 6.
        num_pos_feats (int): sine features per axis, ``3 * num_pos_feats == embed_dims``.
            Defaults to 64.
        dropout (float): dropout on attention weights and output. Defaults to 0.0.
    """

    key_set = 'all_cells'  # key masks are over every cell of the level grid (level_memory)

    def __init__(self,
                 *,
                 embed_dims: int = 192,
                 num_heads: int = 6,
                 num_pos_feats: int = 64,
                 dropout: float = 0.0) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.num_pos_feats = num_pos_feats
        self.attn = nn.MultiheadAttention(embed_dims, num_heads, dropout=dropout, batch_first=True)
        self.dropout = nn.Dropout(dropout)

    def forward(self,
                query: torch.Tensor,
                query_pos: torch.Tensor,
                memory: LevelMemory,
                key_mask: Optional[Sequence[torch.Tensor]] = None) -> torch.Tensor:
        """Attend.

        Args:
            query (torch.Tensor): (B, Q, C).
            query_pos (torch.Tensor): (B, Q, C).
            memory (LevelMemory): the level's active voxels (densified here).
            key_mask (Sequence[torch.Tensor], optional): B (Q, G) bool over every cell of the
                level in linear order, ``True`` = may attend.

        Returns:
            torch.Tensor: (B, Q, C).
        """
        value = densify_memory(memory)  # (B, G, C)
        pos = sine_position_encoding_3d(
            grid_coords(memory.spatial_shape, value.device), memory.spatial_shape,
            self.num_pos_feats)  # (G, C)
        attn_mask = None
        if key_mask is not None:
            blocked = ~unblock_empty_rows(torch.stack(list(key_mask)))  # (B, Q, G)
            attn_mask = blocked.repeat_interleave(self.num_heads, dim=0)  # (B * H, Q, G)
        out, _ = self.attn(
            query + query_pos,
            value + pos.to(value.dtype),
            value,
            attn_mask=attn_mask,
            need_weights=False)
        return query + self.dropout(out)
