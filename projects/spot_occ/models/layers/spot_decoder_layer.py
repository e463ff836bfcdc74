"""Post-norm decoder layer: cross-attn -> LN -> self-attn -> LN -> FFN -> LN.

Glossary: B batch, Q queries (DN + matching), N_b keys of sample b at the level, H heads,
C channels.
"""
from typing import Optional, Sequence

import torch
from mmcv.cnn.bricks.transformer import FFN
from mmdet3d.registry import MODELS
from torch import nn

from .level_memory import LevelMemory


@MODELS.register_module()
class SPOTDecoderLayer(nn.Module):
    """One decoder layer; the cross-attention (SPOT, masked or dense) is built from a config.

    The cross-attention module adds its own residual (SPOT's gated update does so by design).

    Args:
        cross_attn (dict): config of ``SPOTCrossAttention`` or ``MaskedCrossAttention``.
        embed_dims (int): C. Defaults to 192.
        num_heads (int): self-attention heads. Defaults to 6.
        ffn_dims (int): FFN hidden width. Defaults to 1536.
        dropout (float): dropout in self-attention and FFN. Defaults to 0.0.
    """

    def __init__(self,
                 *,
                 cross_attn: dict,
                 embed_dims: int = 192,
                 num_heads: int = 6,
                 ffn_dims: int = 1536,
                 dropout: float = 0.0) -> None:
        super().__init__()
        self.cross_attn = MODELS.build(cross_attn)
        self.self_attn = nn.MultiheadAttention(
            embed_dims, num_heads, dropout=dropout, batch_first=True)
        self.ffn = FFN(
            embed_dims=embed_dims,
            feedforward_channels=ffn_dims,
            num_fcs=2,
            ffn_drop=dropout,
            add_identity=True)
        self.norms = nn.ModuleList(nn.LayerNorm(embed_dims) for _ in range(3))
        self.dropout = nn.Dropout(dropout)

    def forward(self,
                query: torch.Tensor,
                query_pos: torch.Tensor,
                memory: LevelMemory,
                key_mask: Optional[Sequence[torch.Tensor]] = None,
                self_attn_mask: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Refine queries.

        Args:
            query (torch.Tensor): (B, Q, C).
            query_pos (torch.Tensor): (B, Q, C).
            memory (LevelMemory): keys of this layer's level.
            key_mask (Sequence[torch.Tensor], optional): B (Q, N_b) bool over the keys of the
                cross-attention's ``key_set`` (layout of :mod:`.level_memory`), ``True`` = may
                attend.
            self_attn_mask (torch.Tensor, optional): (B * H, Q, Q) bool, ``True`` = blocked
                (``nn.MultiheadAttention`` convention).

        Returns:
            torch.Tensor: (B, Q, C).
        """
        query = self.norms[0](self.cross_attn(query, query_pos, memory, key_mask))
        q_k = query + query_pos
        attended, _ = self.self_attn(q_k, q_k, query, attn_mask=self_attn_mask, need_weights=False)
        query = self.norms[1](query + self.dropout(attended))
        return self.norms[2](self.ffn(query))
