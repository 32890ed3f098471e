"""Readers for the real data sets (dinosaur, homogr) and the generic text formats."""

from .datasets import (
    KnownRotationData,
    load_dinosaur,
    load_homogr_model,
    load_homogr_pair,
    load_known_rotation,
    load_pairs_txt,
)

__all__ = [
    "KnownRotationData",
    "load_dinosaur",
    "load_homogr_model",
    "load_homogr_pair",
    "load_known_rotation",
    "load_pairs_txt",
]
