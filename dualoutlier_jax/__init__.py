"""dualoutlier_jax: outlier removal for multiview geometry by duality (Olsson, Eriksson, Hartley 2010), in JAX.

The public names (the README's "Library" section shows them at work):

* problem builders: :func:`homography_problem`, :func:`triangulation_problem`, :func:`triangulation_1d_problem`,
  :func:`known_rotation_problem`, and :func:`stack_problems` for a batch;
* the algorithms as JAX functions (``jit``, ``vmap``, ``grad``): :func:`l1` (Algorithm 2) and
  :func:`iterated_dual` (Algorithm 1), returning a :class:`Removal`, configured by :class:`PDHG`; :func:`certify`
  re-checks a removal on the host;
* the host entry point :func:`remove_outliers` (certified, with the host finishes as fallback, any backend), the
  Sim-Hartley baseline :func:`iterated_linf`, the host backends :class:`PDHGBackend` and :class:`IPMBackend`, and
  :class:`RCSBackend` (known-rotation LPs by an interior point in JAX on the reduced camera system). The exact
  references, cvxpy with HiGHS / Clarabel, are in :mod:`dualoutlier_jax.reference` behind the ``test`` extra;
* the status vocabulary (:mod:`dualoutlier_jax.status`): every result's ``status`` is a :class:`RESULTS` member
  (compare ``status == RESULTS.certified``; ``RESULTS[status]`` says what to do), and :class:`FINISH` says why a
  compiled exact finish gave up.

Importing the package changes no JAX setting. The solvers work in float64: enable 64-bit floats before building
problems (``jax.config.update("jax_enable_x64", True)``, ``JAX_ENABLE_X64=1`` or ``with jax.enable_x64(True):``);
otherwise the solving functions raise :class:`Float64Required`, which says so.
"""

from .algorithms import (
    OutlierRemovalResult,
    Removal,
    iterated_dual,
    iterated_dual_host,
    iterated_linf,
    l1,
    l1_host,
)
from .algorithms.certify import Certification, certify
from .algorithms.entry import remove_outliers
from .problems.fractional import Problem, stack_problems, with_dtype
from .problems.homography import homography_from_x, homography_problem
from .problems.known_rotation import decode_known_rotation, known_rotation_problem
from .problems.triangulation import triangulation_1d_problem, triangulation_problem
from .solvers.backend import PDHGBackend
from .solvers.certificates import FeasibilityCertificate, InfeasibilityCertificate
from .solvers.ipm import IPMBackend
from .solvers.precision import Float64Required
from .solvers.rcs import RCSBackend
from .solvers.results import ProgramSolution
from .solvers.settings import PDHG
from .status import FINISH, RESULTS

__version__ = "0.2.0"

__all__ = [
    "FINISH",
    "PDHG",
    "RESULTS",
    "Certification",
    "FeasibilityCertificate",
    "Float64Required",
    "IPMBackend",
    "InfeasibilityCertificate",
    "OutlierRemovalResult",
    "PDHGBackend",
    "Problem",
    "ProgramSolution",
    "RCSBackend",
    "Removal",
    "certify",
    "decode_known_rotation",
    "homography_from_x",
    "homography_problem",
    "iterated_dual",
    "iterated_dual_host",
    "iterated_linf",
    "known_rotation_problem",
    "l1",
    "l1_host",
    "remove_outliers",
    "stack_problems",
    "triangulation_1d_problem",
    "triangulation_problem",
    "with_dtype",
]
