"""The paper's path from raw matches: RANSAC, then Algorithm 1 or 2, then bundle adjustment.

:func:`ransac_homography_pipeline` runs, for correspondences ``dst ~ H src`` (pixels) and one threshold
``delta``:

1. RANSAC (:func:`~dualoutlier_jax.ransac.ransac_homography`, JAX; or ``cv2.findHomography`` with
   USAC_MAGSAC, ``front_end="opencv"``) at the threshold ``ransac_delta`` (default ``2 delta``). Its consensus
   set is always taken with the dual methods' own residual (OpenCV's model is re-scored), so "inside RANSAC's
   consensus" means "residual ``<= ransac_delta`` at RANSAC's model".
2. Algorithm 1 (:func:`~dualoutlier_jax.algorithms.iterated_dual`) or 2 (:func:`~dualoutlier_jax.algorithms.l1`)
   on any backend, over RANSAC's consensus set (``scope="consensus"``, the default) or over every
   measurement (``scope="all"``, RANSAC then only reports).
3. Bundle adjustment (:func:`~dualoutlier_jax.refine.refine_homography`, least squares on the transfer
   error) on the final set, from the dual method's homography.

Default ``scope="consensus"``: the dual programs break down when the outliers are a large share of the data
(Algorithm 2 then removes most of the measurements, correct ones included, and its certificate holds for a
small, wrong set; see ``experiments/results/breakdown``), while RANSAC does not. Over the consensus set the
outlier share is small, which is the regime the paper's method is made for (its post-processing role), the
programs are smaller, and the final set still carries the dual method's certificate. The price is that a true
inlier outside RANSAC's consensus set cannot come back; ``scope="all"`` keeps the dual method's guarantees
relative to every measurement, for data with a small outlier share.

Why RANSAC's threshold is looser than ``delta`` by default: RANSAC's consensus set at ``delta`` itself is
consistent (every member has residual ``<= delta`` at RANSAC's model), so Algorithm 1 or 2 over it would
remove nothing and the pipeline would return RANSAC's set unchanged. With ``ransac_delta > delta`` RANSAC
only takes out the gross outliers, and the dual method decides, at ``delta`` and with its certificate, which
of the remaining measurements go; its kept set is consistent at ``delta`` like RANSAC's own set at ``delta``,
but fitted by the program instead of by a minimal sample (``ransac_delta = delta`` gives RANSAC alone).

Every measurement gets one label in ``stage``: ``"ransac"`` (outside the consensus set, ``scope="consensus"``
only), ``"dual"`` (removed by Algorithm 1 or 2) or ``"kept"`` (the final, certified set). ``advice`` lists
messages where the data looks out of a method's range (strings, not Python warnings).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from .algorithms import iterated_dual_host, l1_host
from .algorithms.result import OutlierRemovalResult
from .problems.fractional import residuals, with_mask
from .problems.homography import NUM_UNKNOWNS, homography_from_x, homography_problem, x_from_homography
from .problems.normalise import as_finite_array, check_delta
from .ransac import opencv_homography, ransac_homography
from .refine import RefineResult, refine_homography
from .status import RANSAC, RESULTS, to_json

__all__ = [
    "FRONT_ENDS",
    "METHODS",
    "RANSAC_DELTA_FACTOR",
    "SCOPES",
    "STAGES",
    "RansacPipelineResult",
    "ransac_homography_pipeline",
]

METHODS = ("l1", "iterated-dual")
SCOPES = ("consensus", "all")
FRONT_ENDS = ("jax", "opencv")
STAGES = ("ransac", "dual", "kept")
RANSAC_DELTA_FACTOR = 2.0


class RansacFrontEnd(NamedTuple):
    """The RANSAC stage of a pipeline run (numpy).

    Attributes:
        name: ``"jax"`` or ``"opencv"``.
        H: the RANSAC homography (unit Frobenius norm), None when OpenCV found none.
        consensus: ``(m,)`` bool, residual ``<= delta`` at ``H`` (the dual methods' residual).
        num_hypotheses: minimal samples drawn (JAX front end; None for OpenCV).
        status: a :class:`~dualoutlier_jax.status.RANSAC` member (``converged`` for OpenCV with a model).
        seconds: wall time, compilation included on the first call.
        delta: RANSAC's threshold (pixels).
    """

    name: str
    H: np.ndarray | None
    consensus: np.ndarray
    num_hypotheses: int | None
    status: RANSAC
    seconds: float
    delta: float


class RansacPipelineResult(NamedTuple):
    """Outcome of :func:`ransac_homography_pipeline`.

    Attributes:
        stage: ``(m,)`` str array, one of :data:`STAGES` per measurement.
        inliers: ``(m,)`` bool, the final set (``stage == "kept"``).
        H: the homography after bundle adjustment (``H_dual`` when it was not run), unit Frobenius norm.
        H_dual: the homography at the dual method's ``x``.
        front_end: the :class:`RansacFrontEnd` stage.
        removal: the :class:`~dualoutlier_jax.algorithms.result.OutlierRemovalResult` of Algorithm 1 or 2
            (its ``inliers`` index all ``m`` measurements), None when RANSAC left nothing to run it on.
        refined: the :class:`~dualoutlier_jax.refine.RefineResult`, None without bundle adjustment.
        ba_max_residual: largest final-set residual (px, the problem's norm) at ``H`` after bundle adjustment.
        scope: ``"consensus"`` or ``"all"``.
        status: a :class:`~dualoutlier_jax.status.RESULTS` member: the removal's status (``certified`` when the
            final set is certified), or ``no_consensus``.
        advice: messages where the data looks out of a method's range.
        seconds: wall time per stage (``ransac``, ``dual``, ``bundle_adjustment``).
    """

    stage: np.ndarray
    inliers: np.ndarray
    H: np.ndarray | None
    H_dual: np.ndarray | None
    front_end: RansacFrontEnd
    removal: OutlierRemovalResult | None
    refined: RefineResult | None
    ba_max_residual: float | None
    scope: str
    status: RESULTS
    advice: list[str]
    seconds: dict

    @property
    def certified(self) -> bool:
        return bool(self.status == RESULTS.certified)

    def stage_counts(self) -> dict:
        return {name: int(np.sum(self.stage == name)) for name in STAGES}

    def to_dict(self) -> dict:
        """JSON-ready summary (plain Python types; non-finite floats as they are)."""
        fe = self.front_end
        return {
            "scope": self.scope,
            "status": to_json(self.status),
            "certified": self.certified,
            "stage": [str(s) for s in self.stage],
            "stage_counts": self.stage_counts(),
            "advice": list(self.advice),
            "ransac": {
                "front_end": fe.name,
                "delta": float(fe.delta),
                "status": to_json(fe.status),
                "num_hypotheses": fe.num_hypotheses,
                "consensus": int(np.sum(fe.consensus)),
                "H": None if fe.H is None else np.asarray(fe.H).tolist(),
                "seconds": float(fe.seconds),
            },
            "removal": None if self.removal is None else self.removal.to_dict(),
            "H": None if self.H is None else np.asarray(self.H).tolist(),
            "H_dual": None if self.H_dual is None else np.asarray(self.H_dual).tolist(),
            "bundle_adjustment": None
            if self.refined is None
            else {
                "rms_before": float(self.refined.rms_before),
                "rms_after": float(self.refined.rms_after),
                "steps": int(self.refined.steps),
                "converged": bool(self.refined.converged),
                "max_residual": self.ba_max_residual,
            },
            "seconds": {k: float(v) for k, v in self.seconds.items()},
        }


def _unit(H) -> np.ndarray:
    H = np.asarray(H, np.float64)
    H = H / np.linalg.norm(H)
    return -H if H[2, 2] < 0 else H


def _front_end(src, dst, delta, norm, front_end, key, seed, confidence, max_hypotheses) -> RansacFrontEnd:
    start = time.perf_counter()
    if front_end == "jax":
        result, _ = ransac_homography(
            src, dst, delta, norm=norm, key=key, seed=seed, confidence=confidence, max_hypotheses=max_hypotheses
        )
        return RansacFrontEnd(
            "jax",
            np.asarray(result.model),
            np.asarray(result.inliers, bool),
            int(result.num_hypotheses),
            result.status,
            time.perf_counter() - start,
            delta,
        )
    H, _ = opencv_homography(src, dst, delta, method="magsac", confidence=confidence, max_hypotheses=max_hypotheses)
    consensus = np.zeros(src.shape[0], bool)
    if H is not None:
        problem = homography_problem(src, dst, delta, norm=norm)  # the consensus at RANSAC's threshold
        try:
            x = x_from_homography(problem, H)
            consensus = np.asarray(residuals(problem, x) <= problem.delta_user) & np.asarray(problem.mask)
        except ValueError:  # OpenCV's H outside the problem's chart: nothing it explains counts
            pass
    status = RANSAC.no_consensus if consensus.sum() <= 4 else RANSAC.converged
    return RansacFrontEnd("opencv", H, consensus, None, status, time.perf_counter() - start, delta)


def _dual_problem(src, dst, delta, norm, full, consensus):
    """The problem on the consensus set, Hartley-normalised on its own points (the residuals in pixels are
    the same; the chart is better conditioned), else the full problem masked to it."""
    try:
        return homography_problem(src, dst, delta, norm=norm, mask=consensus)
    except ValueError:  # fewer than 9 or collinear consensus points: keep the full problem's normalisation
        return with_mask(full, consensus)


def _advice(front: RansacFrontEnd, removal, scope, seen, kept, method) -> list[str]:
    name = "Algorithm 1" if method == "iterated-dual" else "Algorithm 2"
    messages = []
    if front.status == RANSAC.hypothesis_limit:
        messages.append(
            "RANSAC stopped at its hypothesis limit before reaching the requested confidence (a small inlier "
            "share); raise max_hypotheses (--ransac-iterations)"
        )
    elif front.status == RANSAC.no_consensus:
        messages.append(
            "RANSAC found no model with more support than a minimal sample: no homography explains these "
            "matches at this delta"
        )
    if removal is None:
        return messages
    if 2 * removal.n_removed > seen:
        where = " of RANSAC's consensus set" if scope == "consensus" else ""
        hint = (
            "RANSAC's consensus set is itself mostly inconsistent at delta (lower ransac_delta or raise delta)"
            if scope == "consensus"
            else "run it over RANSAC's consensus set (scope='consensus', --ransac-scope consensus)"
        )
        messages.append(
            f"{name} removed {removal.n_removed} of {seen} measurements{where} (more than half): the "
            f"outlier share is beyond the method's breakdown point; {hint}"
        )
    if not removal.certified:
        messages.append(f"the final set is not certified ({to_json(removal.status)}): {removal.message}")
    if 0 < kept <= NUM_UNKNOWNS + 1:
        messages.append(
            f"only {kept} matches kept (at most n + 1 = {NUM_UNKNOWNS + 1}): the homography is barely "
            "constrained: such a set is consistent for almost any data"
        )
    return messages


def ransac_homography_pipeline(
    src,
    dst,
    delta: float = 5.0,
    *,
    ransac_delta: float | None = None,
    method: str = "l1",
    norm: str = "linf",
    backend="pdhg",
    scope: str = "consensus",
    front_end: str = "jax",
    key=None,
    seed: int = 0,
    confidence: float = 0.999,
    max_hypotheses: int = 10_000,
    bundle_adjust: bool = True,
) -> RansacPipelineResult:
    """RANSAC, then Algorithm 1 or 2, then bundle adjustment, for ``dst ~ H src`` (module docstring).

    Args:
        src, dst: ``(m, 2)`` correspondences in pixels (``m >= 9``).
        delta: threshold in destination-image pixels of the dual stage (and of the final set).
        ransac_delta: RANSAC's threshold (same residual), ``>= delta``; default ``RANSAC_DELTA_FACTOR * delta``.
        method: ``"l1"`` (Algorithm 2, default) or ``"iterated-dual"`` (Algorithm 1).
        norm: ``"linf"`` (LP) or ``"l2"`` (SOCP); also RANSAC's residual.
        backend: the dual methods' backend (``"exact"``, ``"pdhg"`` or an object).
        scope: ``"consensus"`` (default; the dual method sees RANSAC's consensus set) or ``"all"``.
        front_end: ``"jax"`` (default) or ``"opencv"`` (``cv2.findHomography`` with USAC_MAGSAC; needs the
            ``opencv`` extra).
        key, seed, confidence, max_hypotheses: RANSAC's (:func:`~dualoutlier_jax.ransac.ransac`).
        bundle_adjust: run the final least-squares refinement.

    Returns:
        :class:`RansacPipelineResult`. Its ``status`` is the dual method's: ``certified`` means the final
        set has residuals ``<= delta`` at the dual ``x`` (and, for Algorithm 1, every removed set of the dual
        stage is certified infeasible).

    Raises:
        ValueError: on a bad argument (named), or data :func:`homography_problem` rejects.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if scope not in SCOPES:
        raise ValueError(f"scope must be one of {SCOPES}, got {scope!r}")
    if front_end not in FRONT_ENDS:
        raise ValueError(f"front_end must be one of {FRONT_ENDS}, got {front_end!r}")
    src = as_finite_array(src, "src", (None, 2))
    dst = as_finite_array(dst, "dst", (None, 2))
    delta = check_delta(delta)
    ransac_delta = RANSAC_DELTA_FACTOR * delta if ransac_delta is None else check_delta(ransac_delta, "ransac_delta")
    if ransac_delta < delta:
        raise ValueError(f"ransac_delta must be >= delta = {delta:g}, got {ransac_delta:g}")
    full = homography_problem(src, dst, delta, norm=norm)
    front = _front_end(src, dst, ransac_delta, norm, front_end, key, seed, confidence, max_hypotheses)
    m = src.shape[0]
    consensus = front.consensus
    seconds = {"ransac": front.seconds, "dual": 0.0, "bundle_adjustment": 0.0}
    stage = np.full(m, "kept", dtype=object)
    if scope == "consensus":
        stage[~consensus] = "ransac"
    if scope == "consensus" and not consensus.any():
        stage = stage.astype(str)
        advice = _advice(front, None, scope, 0, 0, method)
        return RansacPipelineResult(
            stage, np.zeros(m, bool), None, None, front, None, None, None, scope, RESULTS.no_consensus, advice, seconds
        )
    problem = _dual_problem(src, dst, delta, norm, full, consensus) if scope == "consensus" else full
    start = time.perf_counter()
    removal = iterated_dual_host(problem, backend) if method == "iterated-dual" else l1_host(problem, backend)
    seconds["dual"] = time.perf_counter() - start
    inliers = np.asarray(removal.inliers, bool)
    stage[np.asarray(problem.mask, bool) & ~inliers] = "dual"
    stage = stage.astype(str)
    H_dual = _unit(homography_from_x(problem, removal.x)) if np.all(np.isfinite(removal.x)) else None
    H, refined, ba_max = H_dual, None, None
    seen = int(np.sum(problem.mask))
    advice = _advice(front, removal, scope, seen, int(inliers.sum()), method)
    if bundle_adjust and H_dual is not None and inliers.sum() >= 4:
        start = time.perf_counter()
        try:
            refined = refine_homography(src, dst, H_dual, inliers=inliers)
        except ValueError as error:
            advice.append(f"bundle adjustment skipped: {error}")
        seconds["bundle_adjustment"] = time.perf_counter() - start
        if refined is not None:
            H = _unit(refined.H)
            try:
                res = np.asarray(residuals(full, x_from_homography(full, H)))
                ba_max = float(res[inliers].max())
            except ValueError:
                ba_max = float("inf")
    return RansacPipelineResult(
        stage, inliers, H, H_dual, front, removal, refined, ba_max, scope, removal.status, advice, seconds
    )
