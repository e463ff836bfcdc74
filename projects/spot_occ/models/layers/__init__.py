"""Decoder building blocks of the SPOT head."""
from .masked_cross_attention import MaskedCrossAttention
from .prototype_attention import prototype_attention
from .spot_cross_attention import SPOTCrossAttention
from .spot_decoder_layer import SPOTDecoderLayer

__all__ = ['MaskedCrossAttention', 'SPOTCrossAttention', 'SPOTDecoderLayer', 'prototype_attention']
