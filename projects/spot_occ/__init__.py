"""SPOT-Occ: sparse prototype-guided transformer for camera-based 3D semantic occupancy.

Importing this package applies the compatibility fixes (:mod:`projects.spot_occ.compat`) and
registers every component (datasets, transforms, models, metrics, hooks) into the mmdet3d
registries, so configs load it with::

    custom_imports = dict(imports=['projects.spot_occ'], allow_failed_imports=False)
"""
from . import compat

compat.apply_all()

from . import datasets, engine, evaluation, models  # noqa: E402,F401

__version__ = '0.1.0'
