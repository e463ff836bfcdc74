"""Denoising query generator: queries, self-attention mask, guidance, fixed assignments."""
import pytest
import torch
from mmdet3d.registry import MODELS

import projects.spot_occ  # noqa: F401

K, C, Q, H = 5, 8, 3, 2


def _generator(**kwargs):
    return MODELS.build(dict(type='DNQueryGenerator', num_classes=K, embed_dims=C, **kwargs))


def test_shapes_meta_and_clean_queries():
    gen = _generator(num_groups=2, label_noise_prob=0.0, feature_noise_std=0.0)
    labels = [torch.tensor([0, 3]), torch.tensor([1])]
    queries, attn_mask, meta = gen(labels, Q, H)
    assert queries.shape == (2, 4, C) and attn_mask.shape == (2 * H, 7, 7)
    assert meta.labels.tolist() == [[0, 3, 0, 3], [1, -1, 1, -1]]
    assert meta.gt_index.tolist() == [[0, 1, 0, 1], [0, -1, 0, -1]]
    torch.testing.assert_close(queries[0, 1], gen.label_embedding.weight[3])
    assert (queries[1, 1] == 0).all()
    pairs = meta.assignments()
    assert pairs[1][0].tolist() == [0, 2] and pairs[1][1].tolist() == [0, 0]


def test_self_attention_mask_structure():
    gen = _generator(num_groups=2)
    _, attn_mask, meta = gen([torch.tensor([0, 3]), torch.tensor([1])], Q, H)
    sample1 = attn_mask[H]  # (L, L) of sample 1, head 0
    num_dn = meta.num_queries
    assert sample1[num_dn:, :num_dn].all()  # matching cannot see DN
    assert not sample1[:, num_dn:].any()  # everybody sees matching queries
    assert sample1[0, 2] and sample1[2, 0]  # groups isolated
    assert sample1[0, 1] and sample1[2, 3]  # padded DN queries invisible
    assert not sample1[0, 0]
    assert torch.equal(attn_mask[0], attn_mask[1])  # same for every head
    assert not attn_mask.all(-1).any()  # no fully blocked row


def test_label_noise_flips_labels():
    gen = _generator(label_noise_prob=1.0, feature_noise_std=0.0)
    torch.manual_seed(0)
    queries, _, meta = gen([torch.zeros(50, dtype=torch.long)], Q, H)
    clean = gen.label_embedding.weight[0]
    flipped = ~torch.isclose(queries[0], clean).all(-1)
    assert flipped.sum() > 25  # about (K-1)/K of them
    assert (meta.labels == 0).all()  # targets stay clean


def test_guidance_masks_and_modes():
    gen = _generator(num_groups=2, guidance='first')
    _, _, meta = gen([torch.tensor([0, 3]), torch.tensor([1])], Q, H)
    presence = [
        torch.tensor([[True, False, False], [False, True, True]]),
        torch.tensor([[False, False, True]])
    ]
    guide = gen.guidance_masks(presence, meta)
    assert guide.shape == (2, 4, 3)
    assert guide[0].tolist() == [[True, False, False], [False, True, True]] * 2
    assert guide[1, 1].all() and guide[1, 2].tolist() == [False, False, True]
    assert gen.guides_layer(0) and not gen.guides_layer(1)
    assert _generator().guides_layer(5)
    unguided = _generator(guidance='none')  # the "w/o GT mask guidance" ablation
    assert not any(unguided.guides_layer(layer) for layer in range(9))
    with pytest.raises(ValueError, match='guidance'):
        _generator(guidance='some')


def test_no_gt_anywhere_gives_no_dn_queries():
    queries, attn_mask, meta = _generator()([torch.zeros(0, dtype=torch.long)], Q, H)
    assert queries.shape == (1, 0, C) and attn_mask.shape == (H, Q, Q) and not attn_mask.any()
