"""Mask-piloted denoising queries (paper sec. III-B, as MP-Former / mmdet's CdnQueryGenerator).

Glossary:
    B: batch size.
    K: classes, empty included (GT objects are one mask per class present, 255 excluded).
    G_b: GT objects of sample b; M = max_b G_b (DN queries are padded to M per group).
    S: ``num_groups`` DN groups; D = S * M DN queries per sample.
    Q: matching queries; L = D + Q queries in the decoder (DN first).
    H: attention heads; C: embed channels; cells: cells of a decoder level grid.

Each DN query starts from the learned embedding of its GT class, whose label is replaced by a
random class with probability ``label_noise_prob`` (semantic noise), plus Gaussian feature
noise of std ``feature_noise_std``. Its targets are the CLEAN label and GT mask (fixed
one-to-one, no matching). In cross-attention it may only select voxels inside its GT mask
max-pooled to the level (``guidance='all'`` every layer, paper; ``'first'`` layer 0 only,
released code; ``'none'`` never, the paper's "w/o GT mask guidance" ablation, Table
ablation_dn: DN queries are then guided like matching queries, by their own previous masks).
DN queries have a zero position embedding. Self-attention: matching queries cannot see DN
queries, DN groups cannot see each other, nobody sees padded DN queries.
"""
from dataclasses import dataclass
from typing import List, Optional, Tuple

import torch
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import nn

GUIDANCE_MODES = ('all', 'first', 'none')


@dataclass
class DNMeta:
    """How the first D decoder queries map to GT objects.

    Args:
        num_groups (int): S.
        max_gt (int): M.
        gt_index (torch.Tensor): (B, D) long GT object index per DN query, -1 for padding.
        labels (torch.Tensor): (B, D) long clean class, -1 for padding.
    """

    num_groups: int
    max_gt: int
    gt_index: torch.Tensor
    labels: torch.Tensor

    @property
    def num_queries(self) -> int:
        return self.num_groups * self.max_gt

    @property
    def valid(self) -> torch.Tensor:
        """(B, D) bool, non-padding DN queries."""
        return self.gt_index >= 0

    def assignments(self) -> List[Tuple[torch.Tensor, torch.Tensor]]:
        """Per sample (query index, GT index) pairs of the fixed one-to-one DN targets."""
        pairs = []
        for gt_index in self.gt_index:
            query_index = torch.nonzero(gt_index >= 0).squeeze(1)
            pairs.append((query_index, gt_index[query_index]))
        return pairs


@MODELS.register_module()
class DNQueryGenerator(BaseModule):
    """Builds noised GT-class queries, the self-attention mask and the cross-attention guidance.

    Args:
        num_classes (int): K.
        embed_dims (int): C. Defaults to 192.
        num_groups (int): S (released code 1, DN-DETR / MP-Former 5). Defaults to 1.
        label_noise_prob (float): semantic-noise flip probability. Defaults to 0.2.
        feature_noise_std (float): std of the Gaussian feature noise. Defaults to 0.1.
        guidance (str): which layers are GT-mask guided: ``'all'``, ``'first'`` or ``'none'``.
            Defaults to 'all'.
        init_cfg (dict, optional): Defaults to None.
    """

    def __init__(self,
                 *,
                 num_classes: int,
                 embed_dims: int = 192,
                 num_groups: int = 1,
                 label_noise_prob: float = 0.2,
                 feature_noise_std: float = 0.1,
                 guidance: str = 'all',
                 init_cfg: Optional[dict] = None) -> None:
        super().__init__(init_cfg=init_cfg)
        if guidance not in GUIDANCE_MODES:
            raise ValueError(f'dn_query_generator.py: guidance must be one of {GUIDANCE_MODES}, '
                             f'got {guidance!r}')
        if num_groups < 1 or not 0.0 <= label_noise_prob <= 1.0:
            raise ValueError('dn_query_generator.py: need num_groups >= 1 and '
                             f'0 <= label_noise_prob <= 1, got {num_groups}, {label_noise_prob}')
        self.num_classes = num_classes
        self.num_groups = num_groups
        self.label_noise_prob = label_noise_prob
        self.feature_noise_std = feature_noise_std
        self.guidance = guidance
        self.label_embedding = nn.Embedding(num_classes, embed_dims)

    def guides_layer(self, layer_index: int) -> bool:
        """Whether DN queries are GT-mask guided in decoder layer ``layer_index``."""
        return self.guidance == 'all' or (self.guidance == 'first' and layer_index == 0)

    def _meta(self, gt_labels: List[torch.Tensor], device: torch.device) -> DNMeta:
        max_gt = max(int(labels.numel()) for labels in gt_labels)
        gt_index = torch.full((len(gt_labels), self.num_groups * max_gt),
                              -1,
                              dtype=torch.long,
                              device=device)
        labels = gt_index.clone()
        for b, sample_labels in enumerate(gt_labels):
            count = sample_labels.numel()
            for group in range(self.num_groups):
                start = group * max_gt
                gt_index[b, start:start + count] = torch.arange(count, device=device)
                labels[b, start:start + count] = sample_labels.to(device)
        return DNMeta(self.num_groups, max_gt, gt_index, labels)

    def attn_mask(self, meta: DNMeta, num_matching: int, num_heads: int) -> torch.Tensor:
        """(B * H, L, L) bool self-attention mask, ``True`` = blocked."""
        num_dn = meta.num_queries
        size = num_dn + num_matching
        device = meta.gt_index.device
        blocked = torch.zeros(size, size, dtype=torch.bool, device=device)
        blocked[num_dn:, :num_dn] = True  # matching queries do not see DN queries
        group = torch.arange(num_dn, device=device) // max(meta.max_gt, 1)
        blocked[:num_dn, :num_dn] = group[:, None] != group[None, :]
        blocked = blocked[None].repeat(meta.gt_index.shape[0], 1, 1)  # (B, L, L)
        blocked[:, :, :num_dn] |= ~meta.valid[:, None, :]  # padded DN queries are invisible
        return blocked.repeat_interleave(num_heads, dim=0)

    def forward(self, gt_labels: List[torch.Tensor], num_matching: int,
                num_heads: int) -> Tuple[torch.Tensor, torch.Tensor, DNMeta]:
        """Noised DN queries of a batch.

        Args:
            gt_labels (list[torch.Tensor]): B tensors (G_b,) long, GT object classes.
            num_matching (int): Q.
            num_heads (int): H of the self-attention.

        Returns:
            tuple: queries (B, D, C), self-attention mask (B * H, L, L) bool (``True`` =
            blocked), :class:`DNMeta`.
        """
        device = self.label_embedding.weight.device
        meta = self._meta(gt_labels, device)
        noised = meta.labels.clamp(min=0)
        flip = torch.rand(noised.shape, device=device) < self.label_noise_prob
        random_labels = torch.randint_like(noised, self.num_classes)
        noised = torch.where(flip, random_labels, noised)
        queries = self.label_embedding(noised)  # (B, D, C)
        queries = queries + torch.randn_like(queries) * self.feature_noise_std
        queries = queries * meta.valid[..., None]
        return queries, self.attn_mask(meta, num_matching, num_heads), meta

    def guidance_masks(self, gt_presence: List[torch.Tensor], meta: DNMeta) -> torch.Tensor:
        """Cells each DN query may attend to at one level.

        Args:
            gt_presence (list[torch.Tensor]): B tensors (G_b, cells) bool, GT object masks
                max-pooled to the level.
            meta (DNMeta): from :meth:`forward`.

        Returns:
            torch.Tensor: (B, D, cells) bool; padding rows are all ``True`` (unguided).
        """
        masks = []
        for presence, gt_index in zip(gt_presence, meta.gt_index):
            rows = presence.new_ones(gt_index.shape[0], presence.shape[1])
            valid = gt_index >= 0
            rows[valid] = presence[gt_index[valid]]
            masks.append(rows)
        return torch.stack(masks)
