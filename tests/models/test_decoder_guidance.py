"""DecoderGuidance: DN rows are the GT masks read at the keys, matching rows the predicted
masks (all allowed without them), in the one key-mask layout for both key sets."""
import pytest
import torch
from mmdet3d.registry import MODELS

import projects.spot_occ  # noqa: F401
from projects.spot_occ.models.heads.dn_query_generator import class_presence_per_cell
from projects.spot_occ.models.layers.decoder_guidance import DecoderGuidance
from projects.spot_occ.models.layers.level_memory import LevelMemory, MaskFeatureGrid
from projects.spot_occ.models.layers.query_guidance import PredictedMaskGuidance
from projects.spot_occ.models.utils.sparse_voxels import SparseVoxels

C, Q, LEVEL, GT = 6, 3, (2, 2, 2), (4, 4, 4)


def _setup():
    gen = torch.Generator().manual_seed(0)
    memory = LevelMemory.from_voxels(
        SparseVoxels.random(LEVEL, 5, C, gen, batch_size=2), torch.zeros(C), C // 3)
    grid = MaskFeatureGrid.from_voxels(SparseVoxels.random(GT, 30, C, gen, batch_size=2))
    gts = [torch.randint(0, 3, GT, generator=gen, dtype=torch.uint8) for _ in range(2)]
    dn = MODELS.build(dict(type='DNQueryGenerator', num_classes=3, embed_dims=C,
                           guidance='first'))(gts, [LEVEL], Q, 2)
    embed = torch.randn(2, dn.num_queries + Q, C, generator=gen)
    return memory, grid, gts, dn, embed


@pytest.mark.parametrize('key_set', ['active_voxels', 'all_cells'])
def test_dn_rows_are_gt_masks_at_the_keys(key_set):
    memory, grid, gts, dn, embed = _setup()
    predicted = PredictedMaskGuidance('mean', grid, [memory], key_set)
    for guided in (None, predicted):
        guidance = DecoderGuidance([memory], key_set, guided, dn)
        masks = guidance.key_mask(0, embed, None)
        expected_matching = [
            torch.ones(Q, memory.num_keys(b, key_set), dtype=torch.bool) for b in range(2)
        ] if guided is None else [m[dn.num_queries:] for m in guided.key_mask(0, embed, None)]
        for b in range(2):
            labels = torch.unique(gts[b]).long()
            presence = class_presence_per_cell(gts[b], labels, LEVEL)  # (G_b, G)
            cells = memory.key_cells(b, key_set)
            presence = presence if cells is None else presence[:, cells]
            assert masks[b].shape == (dn.num_queries + Q, memory.num_keys(b, key_set))
            assert torch.equal(masks[b][:labels.numel()], presence)
            assert torch.equal(masks[b][dn.num_queries:], expected_matching[b])
        # guidance='first': later layers have only the predicted guidance (or none)
        later = guidance.key_mask(1, embed, None)
        assert later is None if guided is None else all(
            torch.equal(x, y) for x, y in zip(later, guided.key_mask(0, embed, None)))


def test_bad_key_set_raises():
    memory = _setup()[0]
    with pytest.raises(ValueError, match='key_set must be one of'):
        memory.key_cells(0, 'cells')
