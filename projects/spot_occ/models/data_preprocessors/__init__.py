"""Data preprocessors."""
from .spot_occ_data_preprocessor import SPOTOccDataPreprocessor

__all__ = ['SPOTOccDataPreprocessor']
