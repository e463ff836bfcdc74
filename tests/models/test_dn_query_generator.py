"""Denoising query generator: from the GT to queries, self-attention mask, guidance and fixed
assignments; GT objects and their presence per level cell."""
import pytest
import torch
from mmdet3d.registry import MODELS

import projects.spot_occ  # noqa: F401
from projects.spot_occ.models.heads.dn_query_generator import (class_presence_per_cell,
                                                               gt_object_labels)

K, C, Q, H = 5, 8, 3, 2
LEVELS = [(3, 1, 1)]


def _generator(**kwargs):
    return MODELS.build(dict(type='DNQueryGenerator', num_classes=K, embed_dims=C, **kwargs))


def _gts(*rows):
    """(3, 1, 1) GT grids, one per row of 3 labels (255 ignored): one cell per level cell."""
    return [torch.tensor(row, dtype=torch.uint8).view(3, 1, 1) for row in rows]


# sample 0: objects 0 (cell 0) and 3 (cells 1, 2); sample 1: object 1 (cell 2)
GTS = _gts([0, 3, 3], [255, 255, 1])


def test_shapes_meta_and_clean_queries():
    gen = _generator(num_groups=2, label_noise_prob=0.0, feature_noise_std=0.0)
    dn = gen(GTS, LEVELS, Q, H)
    queries, attn_mask = dn.queries, dn.self_attn_mask
    assert queries.shape == (2, 4, C) and attn_mask.shape == (2 * H, 7, 7)
    assert dn.labels.tolist() == [[0, 3, 0, 3], [1, -1, 1, -1]]
    assert dn.gt_index.tolist() == [[0, 1, 0, 1], [0, -1, 0, -1]]
    torch.testing.assert_close(queries[0, 1], gen.label_embedding.weight[3])
    assert (queries[1, 1] == 0).all()
    pairs = dn.assignments()
    assert pairs[1][0].tolist() == [0, 2] and pairs[1][1].tolist() == [0, 0]
    dn_part, matching = dn.split(torch.arange(7)[None].expand(2, -1))
    assert dn_part.tolist() == [[0, 1, 2, 3]] * 2 and matching.tolist() == [[4, 5, 6]] * 2


def test_self_attention_mask_structure():
    dn = _generator(num_groups=2)(GTS, LEVELS, Q, H)
    attn_mask = dn.self_attn_mask
    sample1 = attn_mask[H]  # (L, L) of sample 1, head 0
    num_dn = dn.num_queries
    assert sample1[num_dn:, :num_dn].all()  # matching cannot see DN
    assert not sample1[:, num_dn:].any()  # everybody sees matching queries
    assert sample1[0, 2] and sample1[2, 0]  # groups isolated
    assert sample1[0, 1] and sample1[2, 3]  # padded DN queries invisible
    assert not sample1[0, 0]
    assert torch.equal(attn_mask[0], attn_mask[1])  # same for every head
    assert not attn_mask.all(-1).any()  # no fully blocked row


def test_label_noise_flips_labels():
    gen = _generator(num_groups=10, label_noise_prob=1.0, feature_noise_std=0.0)
    torch.manual_seed(0)
    dn = gen(_gts([0, 1, 2]) + _gts([3, 4, 255]), LEVELS, Q, H)  # 10 groups of 3: 60 queries
    clean = gen.label_embedding.weight[dn.labels.clamp(min=0)]  # (B, D, C)
    flipped = ~torch.isclose(dn.queries[dn.valid], clean[dn.valid]).all(-1)
    assert flipped.numel() == 50 and flipped.sum() > 25  # about (K-1)/K of them
    assert dn.labels[0].tolist() == [0, 1, 2] * 10  # targets stay clean
    assert dn.labels[1].tolist() == [3, 4, -1] * 10


def test_guidance_masks_and_modes():
    gen = _generator(num_groups=2, guidance='first')
    dn = gen(GTS, LEVELS * 2, Q, H)
    guide = dn.guidance(0, 1)
    assert guide.shape == (2, 4, 3)
    assert guide[0].tolist() == [[True, False, False], [False, True, True]] * 2
    assert guide[1, 1].all() and guide[1, 2].tolist() == [False, False, True]
    assert dn.guides_layer(0) and not dn.guides_layer(1) and dn.guidance(1, 1) is None
    assert _generator()(GTS, LEVELS, Q, H).guides_layer(5)
    unguided = _generator(guidance='none')(GTS, LEVELS, Q, H)  # "w/o GT mask guidance" ablation
    assert not any(unguided.guides_layer(layer) for layer in range(9))
    assert unguided.guidance(0, 0) is None
    with pytest.raises(ValueError, match='guidance'):
        _generator(guidance='some')


def test_no_gt_anywhere_gives_no_dn_queries():
    dn = _generator()(_gts([255, 255, 255]), LEVELS, Q, H)
    queries, attn_mask = dn.queries, dn.self_attn_mask
    assert queries.shape == (1, 0, C) and attn_mask.shape == (H, Q, Q) and not attn_mask.any()


def test_gt_objects_are_the_classes_present():
    gt = torch.tensor([[[4, 255], [0, 4]]], dtype=torch.uint8)
    assert gt_object_labels(gt, K).tolist() == [0, 4]
    with pytest.raises(ValueError, match='GT label 4 >= num_classes 4'):
        gt_object_labels(gt, 4)


def test_class_presence_ignores_255():
    gt = torch.zeros(4, 4, 2, dtype=torch.uint8)
    gt[0, 0, 0] = 3
    gt[3, 3, 1] = 255
    presence = class_presence_per_cell(gt, torch.tensor([0, 3]), (2, 2, 1))
    assert presence[1].tolist() == [True, False, False, False]
    assert presence[0].tolist() == [True, True, True, True]
