"""Occupancy heads."""
from .dn_query_generator import DNQueryGenerator
from .spot_head import SPOTHead

__all__ = ['DNQueryGenerator', 'SPOTHead']
