"""Tests of the sparse feature pyramid and its voxel ops: lookup, transposed upsampling against
a dense ConvTranspose3d, output sets and grid sizes."""
import pytest
import torch
import torch.nn.functional as F

pytest.importorskip('spconv.pytorch', reason='spconv is needed for the sparse pyramid')
pytest.importorskip('mmdet3d', reason='mmdet3d is needed to register the pyramid')

from projects.spot_occ.models.backbones import SparseUNetEncoder  # noqa: E402
from projects.spot_occ.models.necks import SparseFeaturePyramid  # noqa: E402
from projects.spot_occ.models.necks import sparse_voxel_ops  # noqa: E402
from projects.spot_occ.models.utils.sparse_voxels import SparseVoxels  # noqa: E402
from tests.models.sparse_inputs import random_voxels  # noqa: E402


def test_lookup_voxels_finds_matches_and_flags_misses():
    keys = torch.tensor([[0, 1, 2, 3], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=torch.int32)
    queries = torch.tensor([[0, 0, 0, 1], [1, 0, 0, 0], [0, 3, 3, 3]], dtype=torch.int32)
    index, found = sparse_voxel_ops.lookup_voxels(queries, keys, (4, 4, 4))
    assert found.tolist() == [True, True, False]
    assert index[:2].tolist() == [2, 1]


def test_transposed_upsample_equals_dense_conv_transpose():
    torch.manual_seed(0)
    coarse = random_voxels((4, 4, 3), 20, 3, batch_size=2)
    weight = torch.randn(8, 3, 5)
    # every child of every active coarse voxel, restricted to a (8, 8, 5) fine grid
    children = torch.stack(torch.meshgrid(*[torch.arange(2)] * 3, indexing='ij'), -1).view(8, 3)
    fine = coarse.coords[:, None, 1:] * 2 + children.int()  # (V_c, 8, 3)
    fine = torch.cat([coarse.coords[:, None, :1].expand(-1, 8, 1), fine], -1).view(-1, 4)
    fine = fine[fine[:, 3] < 5]
    out = sparse_voxel_ops.transposed_upsample(coarse, fine, weight, (2, 2, 2))
    dense_weight = weight.view(2, 2, 2, 3, 5).permute(3, 4, 0, 1, 2)  # (C_in, C_out, 2, 2, 2)
    dense = F.conv_transpose3d(coarse.to_dense(), dense_weight, stride=2)  # (B, 5, 8, 8, 6)
    b, x, y, z = fine.long().unbind(1)
    torch.testing.assert_close(out, dense[b, :, x, y, z], atol=1e-5, rtol=1e-5)


def test_transposed_upsample_raises_on_missing_parent():
    coarse = SparseVoxels(torch.zeros(1, 4, dtype=torch.int32), torch.ones(1, 2), (2, 2, 2), 1)
    with pytest.raises(ValueError, match='sparse_voxel_ops.py'):
        sparse_voxel_ops.transposed_upsample(coarse, torch.tensor([[0, 3, 3, 3]]),
                                             torch.ones(8, 2, 2), (2, 2, 2))


@pytest.mark.parametrize('grid, levels_shape', [
    ((128, 128, 10), [(16, 16, 2), (32, 32, 3), (64, 64, 5)]),
    ((128, 128, 16), [(16, 16, 2), (32, 32, 4), (64, 64, 8)]),
])
def test_pyramid_levels_coarse_to_fine_on_encoder_sets(grid, levels_shape):
    import projects.spot_occ.compat  # noqa: F401  (spconv CPU backward)
    encoder = SparseUNetEncoder(
        in_channels=8,
        channels=(8, 16, 32, 64),
        num_blocks=(1, 1, 0, 0),
        completion=(True, True, True, False))
    pyramid = SparseFeaturePyramid(in_channels=(8, 16, 32, 64), out_channels=32, num_groups=8)
    voxels = random_voxels(grid, 40, 8, batch_size=2)
    encoded = encoder(voxels)
    levels, mask_features = pyramid(encoded)
    assert [lvl.spatial_shape for lvl in levels] == levels_shape
    assert mask_features.spatial_shape == grid
    for out, enc in zip(levels + [mask_features], encoded[:0:-1] + encoded[:1]):
        assert out.num_channels == 32
        assert {tuple(c) for c in out.coords.tolist()} == {tuple(c) for c in enc.coords.tolist()}
    (sum(lvl.feats.sum() for lvl in levels) + mask_features.feats.sum()).backward()
    assert all(p.grad is not None for p in pyramid.parameters())
