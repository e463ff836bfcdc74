"""Dense masked cross-attention baseline and mask pooling onto levels."""
import pytest
import torch

import projects.spot_occ  # noqa: F401
from projects.spot_occ.models.layers import MaskedCrossAttention
from projects.spot_occ.models.layers.level_memory import LevelMemory
from projects.spot_occ.models.layers.mask_pooling import (level_cell_index, pool_masks_to_level,
                                                          pooling_factor)
from projects.spot_occ.models.layers.masked_cross_attention import densify_memory
from projects.spot_occ.models.utils.sparse_voxels import SparseVoxels

SHAPE = (3, 2, 2)  # 12 cells


def _memory(channels=6):
    coords = torch.tensor([[1, 0, 0, 1], [0, 2, 1, 0], [0, 0, 0, 0], [1, 1, 1, 1]],
                          dtype=torch.int32)
    voxels = SparseVoxels(coords, torch.randn(4, channels), SHAPE, 2)
    return LevelMemory.from_voxels(voxels, torch.randn(channels), num_pos_feats=2)


def test_densify_places_active_voxels_and_level_embedding():
    memory = _memory()
    dense = densify_memory(memory)
    assert dense.shape == (2, 12, 6)
    assert memory.offsets == [0, 2, 4]
    cells = memory.cell_index()
    torch.testing.assert_close(dense[0, cells[:2]], memory.feats[:2])
    empty = torch.ones(12, dtype=torch.bool)
    empty[cells[:2]] = False
    torch.testing.assert_close(dense[0, empty], memory.level_embed.expand(int(empty.sum()), -1))


def test_mask_restricts_attention_and_blocked_rows_are_unblocked():
    torch.manual_seed(0)
    memory = _memory()
    attn = MaskedCrossAttention(embed_dims=6, num_heads=2, num_pos_feats=2).eval()
    query, query_pos = torch.randn(2, 3, 6), torch.randn(2, 3, 6)
    plain = attn(query, query_pos, memory)
    blocked = torch.zeros(2, 3, 12, dtype=torch.bool)
    torch.testing.assert_close(attn(query, query_pos, memory, blocked), plain)
    allowed = torch.zeros(2, 3, 12, dtype=torch.bool)
    allowed[:, :, 5] = True  # only one cell: output = query + out_proj(v_proj(value[5]))
    out = attn(query, query_pos, memory, allowed)
    value = densify_memory(memory)[:, 5]  # (B, C)
    w_v = attn.attn.in_proj_weight[12:]
    b_v = attn.attn.in_proj_bias[12:]
    expected = query + attn.attn.out_proj(value @ w_v.t() + b_v)[:, None]
    torch.testing.assert_close(out, expected)


def test_pooling_factor_follows_stride_two_hierarchy():
    assert pooling_factor((128, 128, 10), (32, 32, 3)) == 4
    assert pooling_factor((512, 512, 40), (16, 16, 2)) == 32
    # Occ3D's LSS grid: 100 -> 50 -> 25 -> 13 and 8 -> 4 -> 2 -> 1, not a divisible chain
    assert pooling_factor((100, 100, 8), (25, 25, 2)) == 4
    assert pooling_factor((100, 100, 8), (13, 13, 1)) == 8
    assert pooling_factor((50, 50, 8), (7, 7, 1)) == 8
    with pytest.raises(ValueError, match='does not pool'):
        pooling_factor((100, 100, 8), (12, 12, 1))  # no stride-2 chain gives 12
    coords = torch.tensor([[127, 0, 9], [4, 3, 7]])
    cells = level_cell_index(coords, (128, 128, 10), (32, 32, 3))
    assert cells.tolist() == [(31 * 32 + 0) * 3 + 2, (1 * 32 + 0) * 3 + 1]


def test_pool_masks_is_max_over_children():
    coords = torch.tensor([[0, 0, 0], [1, 1, 1], [2, 0, 0], [3, 1, 0]])
    masks = torch.tensor([[True, False, False, False], [False, False, False, True]])
    cells = level_cell_index(coords, (4, 2, 2), (2, 1, 1))
    assert pool_masks_to_level(masks, cells, 2).tolist() == [[True, False], [False, True]]
