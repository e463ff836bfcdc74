"""SPOT-Occ models: importing this package registers every component in mmdet3d's MODELS."""
from . import backbones  # noqa: F401
from . import data_preprocessors  # noqa: F401
from . import detectors  # noqa: F401
from . import heads  # noqa: F401
from . import layers  # noqa: F401
from . import losses  # noqa: F401
from . import necks  # noqa: F401
from . import view_transformers  # noqa: F401
from .utils import SparseVoxels  # noqa: F401
