"""Outlier-removal algorithms over any backend."""

from .backends import BACKENDS, resolve_backend
from .iterated_dual import iterated_dual
from .l1 import l1
from .linf import iterated_linf
from .result import OutlierRemovalResult, RemovalStatus

__all__ = [
    "BACKENDS",
    "OutlierRemovalResult",
    "RemovalStatus",
    "iterated_dual",
    "iterated_linf",
    "l1",
    "resolve_backend",
]
