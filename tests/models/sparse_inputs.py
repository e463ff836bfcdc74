"""Random sparse inputs shared by the sparse encoder and pyramid tests."""
import torch

from projects.spot_occ.models.utils.sparse_voxels import SparseVoxels


def random_voxels(grid, num_voxels, channels, batch_size=1, seed=0) -> SparseVoxels:
    """``num_voxels`` distinct random active voxels per sample of a ``grid`` (X, Y, Z)."""
    generator = torch.Generator().manual_seed(seed)
    coords = []
    for b in range(batch_size):
        flat = torch.randperm(grid[0] * grid[1] * grid[2], generator=generator)[:num_voxels]
        x, rest = flat // (grid[1] * grid[2]), flat % (grid[1] * grid[2])
        coords.append(torch.stack([torch.full_like(x, b), x, rest // grid[2], rest % grid[2]], 1))
    coords = torch.cat(coords).int()  # (V, 4) [b, x, y, z]
    feats = torch.randn(coords.shape[0], channels, generator=generator)
    return SparseVoxels(coords, feats, grid, batch_size)
