"""Bundle adjustment on the inliers: homographies, triangulated points, structure and motion.

Every refinement minimises a sum of squared reprojection (transfer) errors in pixels,

    F(theta) = 1/2 sum_i ||r_i(theta)||^2,   r_i in R^2 (pixels),

over the inlier residuals only, and reports

    rms = sqrt(mean_i ||r_i||^2)

before and after (the RMS of the residual vectors' Euclidean norms, as the paper's Table 2). With
Gaussian noise sigma per coordinate and ``d`` free parameters fitted to ``N`` residual vectors, the
expected minimum is ``rms^2 ~ 2 sigma^2 (1 - d / (2N))``.

* :func:`refine_homography`: ``H`` (8 dof) with one-sided transfer error ``r_i = pi(H s_i) - d_i`` in the
  destination image; optimistix Levenberg-Marquardt with a dense QR solve (the Jacobian is ``2m x 8``).
* :func:`refine_point`: one point ``X`` (3 dof) in ``m`` cameras; the same solver (``2m x 3``).
* :func:`refine_structure_and_motion`: full cameras and all points. The Jacobian is never formed as a
  matrix: per observation it has a ``2 x d_c`` camera block and a ``2 x 3`` point block, and each
  Levenberg-Marquardt step eliminates the points with a Schur complement onto the cameras (see
  :func:`_schur_lm`), through :mod:`dualoutlier_jax.solvers.schur`, the code the known-rotation interior point
  solves its Newton systems with. The reduced camera system ``(d_c C) x (d_c C)`` is dense (216 x 216 for the
  dinosaur's 36 cameras), the point blocks are 3x3.

Every refinement runs in float64 and raises :class:`~dualoutlier_jax.Float64Required` when the caller has not
enabled 64-bit floats (the library changes no JAX setting).

Why not optimistix for the large problem: ``optimistix.LevenbergMarquardt`` accepts a matrix-free
``lineax.Normal(lineax.CG(...))`` (its Jacobian is a ``jax.linearize`` operator), but on the dinosaur
(16222 inlier observations, K fixed) unpreconditioned CG on ``J^T J + lambda I`` did not reach
``rtol = 1e-6`` within 50 or 200 iterations (points and cameras live on very different scales), the
linear solve then reported ``max_steps_reached`` and optimistix stopped after one step with the RMS
unchanged (0.4951 px); the exact Schur step converges (to 0.4336 px). The small problems use optimistix.
"""

from .common import PointRefineResult, RefineResult, StructureRefineResult, rms, rodrigues
from .small import refine_homography, refine_point
from .structure import refine_structure_and_motion, triangulate_linear

__all__ = [
    "PointRefineResult",
    "RefineResult",
    "StructureRefineResult",
    "refine_homography",
    "refine_point",
    "refine_structure_and_motion",
    "rms",
    "rodrigues",
    "triangulate_linear",
]
