"""SPOT-Occ models: importing this package registers every component in mmdet3d's MODELS."""
from . import (
    backbones,
    data_preprocessors,
    detectors,
    heads,
    layers,
    losses,  # noqa: F401
    necks,
    view_transformers)
from .utils import SparseVoxels  # noqa: F401
