"""Detectors."""
from .spot_occ import SPOTOcc

__all__ = ['SPOTOcc']
