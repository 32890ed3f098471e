"""Outlier-removal algorithms: the paper's two as JAX functions, their host loops over any backend, and the
Sim-Hartley baseline."""

from .backends import BACKENDS, resolve_backend
from .host_iterated_dual import iterated_dual_host
from .host_l1 import l1_host
from .iterated_dual import iterated_dual
from .l1 import l1
from .linf import iterated_linf
from .removal import Removal
from .result import OutlierRemovalResult

__all__ = [
    "BACKENDS",
    "OutlierRemovalResult",
    "Removal",
    "iterated_dual",
    "iterated_dual_host",
    "iterated_linf",
    "l1",
    "l1_host",
    "resolve_backend",
]
