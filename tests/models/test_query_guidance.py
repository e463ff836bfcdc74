"""Predicted-mask guidance: both pooling rules against brute force over the full mask logits, in
the one key-mask layout (all cells for the dense baselines, active voxels for SPOT)."""
import pytest
import torch

from projects.spot_occ.models.layers.level_memory import LevelMemory, MaskFeatureGrid
from projects.spot_occ.models.layers.query_guidance import PredictedMaskGuidance
from projects.spot_occ.models.utils.sparse_voxels import SparseVoxels

C, L = 6, 4
NESTED = (8, 8, 5), [(2, 2, 2), (4, 4, 3)]  # factors 4 and 2 (z 5 -> 2 / 3): 4 pools from 2
NOT_NESTED = (12, 12, 6), [(4, 4, 2), (6, 6, 3)]  # factors 3 and 2: both pool from the voxels


def _voxels(shape, num_voxels, batch, seed):
    return SparseVoxels.random(
        shape, num_voxels, C, torch.Generator().manual_seed(seed), batch_size=batch)


def _setup(batch=2, grids=NESTED):
    mask_shape, level_shapes = grids
    grid = MaskFeatureGrid.from_voxels(_voxels(mask_shape, 120, batch, seed=0))
    memories = [
        LevelMemory.from_voxels(
            _voxels(shape, shape[0] * shape[1] * shape[2] // 2, batch, seed=i + 1), torch.zeros(C),
            C // 3) for i, shape in enumerate(level_shapes)
    ]
    embed = torch.randn(batch, L, C, generator=torch.Generator().manual_seed(9))
    masks = [embed[b] @ grid.feats[grid.rows(b)].t() for b in range(batch)]  # (L, V_b)
    return grid, memories, embed, masks


def _brute_force(grid, memory, masks, reduce):
    """(B, L, G): reduce the logits of each cell's mask-grid voxels, threshold at 0."""
    factor = grid.spatial_shape[0] // memory.spatial_shape[0]
    size_y, size_z = memory.spatial_shape[1:]
    out = torch.zeros(len(masks), L, memory.num_cells, dtype=torch.bool)
    for b, logits in enumerate(masks):
        coords = grid.coords[grid.rows(b)] // factor
        cells = (coords[:, 0] * size_y + coords[:, 1]) * size_z + coords[:, 2]
        for cell in cells.unique().tolist():
            out[b, :, cell] = reduce(logits[:, cells == cell]) >= 0
    return out


@pytest.mark.parametrize('grids', [NESTED, NOT_NESTED])
@pytest.mark.parametrize('pooling,reduce', [('max', lambda x: x.amax(-1)),
                                            ('mean', lambda x: x.mean(-1))])
def test_pooling_rules_equal_brute_force(pooling, reduce, grids):
    grid, memories, embed, masks = _setup(grids=grids)
    guidance = PredictedMaskGuidance(pooling, grid, memories)
    assert guidance.needs_masks == (pooling == 'max')
    for level, memory in enumerate(memories):
        expected = _brute_force(grid, memory, masks, reduce)
        got = torch.stack(guidance.key_mask(level, embed, masks if pooling == 'max' else None))
        assert got.shape == (2, L, memory.num_cells)
        assert torch.equal(got, expected)
        assert expected.any() and not expected.all()  # the check can fail


def test_mean_rule_on_active_cells_only():
    grid, memories, embed, masks = _setup()
    everywhere = PredictedMaskGuidance('mean', grid, memories, 'all_cells')
    active_only = PredictedMaskGuidance('mean', grid, memories, 'active_voxels')
    for level, memory in enumerate(memories):
        full = everywhere.key_mask(level, embed, None)
        rows = active_only.key_mask(level, embed, None)  # B (L, V_b) over the active voxels
        for b in range(2):
            cells = memory.cell_index()[memory.rows(b)]
            part = torch.zeros(L, memory.num_cells, dtype=torch.bool)
            part[:, cells] = rows[b]
            active = torch.zeros(memory.num_cells, dtype=torch.bool)
            active[cells] = True
            assert torch.equal(part[:, active], full[b][:, active])
            assert not part[:, ~active].any()


def test_max_rule_needs_the_masks_and_bad_pooling_raises():
    grid, memories, embed, _ = _setup(batch=1)
    with pytest.raises(ValueError, match='needs the mask logits'):
        PredictedMaskGuidance('max', grid, memories).key_mask(0, embed, None)
    with pytest.raises(ValueError, match='pooling must be one of'):
        PredictedMaskGuidance('sum', grid, memories)


@pytest.mark.parametrize('pooling', ['max', 'mean'])
def test_active_voxel_masks_are_the_all_cell_masks_at_the_active_voxels(pooling):
    grid, memories, embed, masks = _setup()
    grid = MaskFeatureGrid.from_voxels(_voxels(NESTED[0], 25, 2, seed=3))  # sparse
    masks = [embed[b] @ grid.feats[grid.rows(b)].t() for b in range(2)]
    all_cells = PredictedMaskGuidance(pooling, grid, memories, 'all_cells')
    active_voxels = PredictedMaskGuidance(pooling, grid, memories, 'active_voxels')
    empty_active_cells = 0
    for level, memory in enumerate(memories):
        dense = all_cells.key_mask(level, embed, masks)
        rows = active_voxels.key_mask(level, embed, masks)
        occupied = _brute_force(grid, memory, masks, lambda x: x.amax(-1) * 0).any(1)  # (B, G)
        for b in range(2):
            cells = memory.cell_index()[memory.rows(b)]
            assert rows[b].shape == (L, cells.numel())
            assert torch.equal(rows[b], dense[b][:, cells])
            assert not rows[b][:, ~occupied[b, cells]].any()
            empty_active_cells += int((~occupied[b, cells]).sum())
    assert empty_active_cells > 0  # some active voxels hold no mask-grid voxel: never allowed
