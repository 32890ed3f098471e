"""The exact finishes: a PDHG point turned into a certified LP vertex or SOCP KKT point.

* host (float64 numpy; the fallback and verifier path, :class:`~dualoutlier_jax.solvers.backend.PDHGBackend`):
  :mod:`.host_l1` (Algorithm 2's LP), :mod:`.host_feasibility` (Algorithm 1's LP), :mod:`.host_cones` (both SOCPs by
  Newton), :mod:`.host_cuts` (the feasibility SOCP by cut LPs), glued to PDHG's output by :mod:`.host`;
* compiled (fixed shapes, inside a trace; :mod:`dualoutlier_jax.solvers.traced`): :mod:`.compiled_lp` (both LPs) and
  :mod:`.compiled_cones` (both SOCPs);
* :mod:`.checks`: the tolerances and acceptance rules they all share.
"""

from .checks import CLASSIFY_TOL, CONE_STATIONARITY_TOL, DUAL_TOL, GAP_TOL
from .compiled_cones import ConeFinish, cone_heights, l1_socp_finish, socp_feasibility_finish, socp_l1_finish
from .compiled_lp import VertexFinish, feasibility_vertex_finish, l1_vertex_finish, vertex_finish
from .host_cones import finish_socp_feasibility, finish_socp_l1
from .host_cuts import socp_feasibility_by_cuts
from .host_feasibility import finish_feasibility
from .host_l1 import finish_l1
from .host_rows import FinishResult

__all__ = [
    "CLASSIFY_TOL",
    "CONE_STATIONARITY_TOL",
    "DUAL_TOL",
    "GAP_TOL",
    "ConeFinish",
    "FinishResult",
    "VertexFinish",
    "cone_heights",
    "feasibility_vertex_finish",
    "l1_socp_finish",
    "l1_vertex_finish",
    "finish_feasibility",
    "finish_l1",
    "finish_socp_feasibility",
    "finish_socp_l1",
    "socp_feasibility_by_cuts",
    "socp_feasibility_finish",
    "socp_l1_finish",
    "vertex_finish",
]
