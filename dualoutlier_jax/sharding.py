"""Batches and large problems sharded over every visible device with :mod:`jax.sharding`.

Two kinds of parallelism, both on a 1-D :class:`jax.sharding.Mesh`:

* **A batch of problems** (:func:`solve_batch_sharded`): the batch axis is split over the devices. The batch
  is padded to a multiple of the device count with dummy problems (copies of the first problem with every
  measurement inactive, which PDHG finishes at its first check: ``P(x) = 0``), and
  :func:`~dualoutlier_jax.solvers.pdhg.pdhg_core` runs inside :func:`jax.shard_map` on each device's block
  (``lax.map`` or ``vmap`` as :attr:`PDHGBackend.batch_mode` says). The blocks never communicate, so every
  problem sees exactly the arithmetic of the one-device batch. The exact finish then runs per problem on the
  host, as in :meth:`PDHGBackend.solve_batch`.
* **One problem with many measurements** (known-rotation structure and motion): the measurement
  (observation) axis is split. :func:`shard_measurements` pads it to a multiple of the device count with
  masked measurements and places each per-measurement leaf with ``NamedSharding(mesh, P("obs"))``; ``x``
  and the scalars are replicated. :func:`sharded_forward` and :func:`sharded_adjoint` apply ``K`` and
  ``K^T`` with :func:`jax.shard_map`: the forward map is local (a gather of ``x[cols]``), the transpose is
  a local segment sum followed by ``lax.psum`` over the devices. Handing a sharded problem to
  :meth:`PDHGBackend.solve` runs the whole PDHG loop partitioned by XLA (the same segment sums become
  all-reduces), with ``x`` replicated.

Multi-host (several processes, each with its local devices): call, in every process and before any other JAX
call, ``jax.distributed.initialize(coordinator_address="host0:1234", num_processes=N, process_id=i)`` (on
Cloud TPU and SLURM / Open MPI clusters ``jax.distributed.initialize()`` finds them itself); ``jax.devices()``
then lists the devices of all processes and the meshes built here span them. Every process runs the same
program on the same batch (built from the same seed or file); the outputs come back to every process.
"""

from __future__ import annotations

import functools
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from .problems.fractional import MEASUREMENT_FIELDS, Problem, pad_measurements  # noqa: F401 (re-exported)
from .solvers.operators import Operator, adjoint, forward
from .solvers.pdhg import PDHGBackend, _batched_core, _to_host
from .solvers.results import ProgramSolution

BATCH_AXIS = "batch"
MEASUREMENT_AXIS = "obs"


def device_mesh(axis_name: str = BATCH_AXIS, devices=None) -> Mesh:
    """A 1-D mesh named ``axis_name`` over ``devices`` (default: every device ``jax.devices()`` lists)."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("devices must hold at least one device")
    return Mesh(np.asarray(devices), (axis_name,))


def _axis(mesh: Mesh) -> str:
    if len(mesh.axis_names) != 1:
        raise ValueError(f"mesh must be 1-D, got axes {mesh.axis_names}")
    return mesh.axis_names[0]


def _pad_leading(tree, extra: int):
    """Append ``extra`` copies of entry 0 along the leading axis of every leaf."""
    if extra == 0:
        return tree
    return jax.tree_util.tree_map(
        lambda leaf: jnp.concatenate([leaf, jnp.repeat(leaf[:1], extra, axis=0)], axis=0), tree
    )


@functools.partial(jax.jit, static_argnames=("program", "check_every", "mode", "mesh"))
def sharded_batched_core(
    problem_batch, active, weights, x0, y0, tol, max_iterations, *, program, check_every, mode, mesh
):
    """:func:`~dualoutlier_jax.solvers.pdhg.pdhg_core` over a batch whose leading axis (a multiple of the mesh
    size) is split over ``mesh``; each device runs its block in sequence (``mode="map"``) or vectorised
    (``"vmap"``) and the outputs keep the batch sharding."""
    spec = P(_axis(mesh))

    def local(problem, active, weights, x0, y0, tol, max_iterations):
        return _batched_core(
            problem, active, weights, x0, y0, tol, max_iterations, program=program, check_every=check_every, mode=mode
        )

    return jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(spec, spec, spec, spec, spec, P(), P()),
        out_specs=spec,
        check_vma=False,
    )(problem_batch, active, weights, x0, y0, jnp.asarray(tol), jnp.asarray(max_iterations))


def solve_batch_sharded(
    problem_batch: Problem,
    program: str,
    backend: PDHGBackend | None = None,
    *,
    active=None,
    weights=None,
    mesh: Mesh | None = None,
) -> list[ProgramSolution]:
    """:meth:`PDHGBackend.solve_batch` with the batch sharded over ``mesh`` (default: all devices).

    The batch (one leading axis, ``B`` problems) is padded to a multiple of the mesh size with inactive
    dummies, the PDHG core runs on every device's block, and the results of the ``B`` real problems are
    finished on the host exactly as :meth:`PDHGBackend.solve_batch` finishes them (same statuses, same
    fallbacks). With the same ``backend`` the results equal the one-device ``solve_batch`` ones.
    """
    backend = PDHGBackend() if backend is None else backend
    if not isinstance(backend, PDHGBackend):
        raise TypeError(f"backend must be a PDHGBackend, got {type(backend).__name__}")
    mesh = device_mesh(BATCH_AXIS) if mesh is None else mesh
    axis = _axis(mesh)
    start = time.perf_counter()
    problems, inputs, (act, wts, x0, y0), tol = backend.batch_inputs(problem_batch, program, active, weights)
    B = len(problems)
    extra = (-B) % mesh.size
    core_problem = _pad_leading(backend._core_problem(problem_batch), extra)
    act = np.concatenate([act, np.zeros((extra,) + act.shape[1:], bool)])
    wts, x0, y0 = (np.concatenate([v, np.repeat(v[:1], extra, axis=0)]) for v in (wts, x0, y0))
    sharding = NamedSharding(mesh, P(axis))
    placed = jax.device_put((core_problem, act, wts, x0, y0), sharding)
    outs = sharded_batched_core(
        *placed,
        tol,
        backend.max_iterations,
        program=program,
        check_every=backend.check_every,
        mode=backend.resolved_batch_mode(),
        mesh=mesh,
    )
    outs = jax.tree_util.tree_map(lambda leaf: leaf[:B], _to_host(outs))
    compiled = backend.batch_compiled_finish(problem_batch, program, inputs, outs.x, outs.z)
    return backend.finish_batch(problems, inputs, outs, program, time.perf_counter() - start, compiled)


def measurement_specs(problem: Problem, axis: str = MEASUREMENT_AXIS) -> Problem:
    """The pytree of partition specs of a single problem sharded over its measurements: ``P(axis)`` on the
    per-measurement leaves, ``P()`` (replicated) on ``delta``, ``depth_weight`` and ``aux``."""
    specs = jax.tree_util.tree_map(lambda _: P(), problem)
    return eqx.tree_at(
        lambda p: tuple(getattr(p, name) for name in MEASUREMENT_FIELDS),
        specs,
        tuple(P(axis) for _ in MEASUREMENT_FIELDS),
        is_leaf=lambda leaf: isinstance(leaf, P),
    )


def operator_specs(axis: str = MEASUREMENT_AXIS) -> Operator:
    """Partition specs of an :class:`~dualoutlier_jax.solvers.operators.Operator` sharded over measurements
    (the column scale is replicated)."""
    return Operator(*(P(axis) for _ in Operator._fields[:-1]), scale=P())


def shard_measurements(problem: Problem, mesh: Mesh | None = None) -> Problem:
    """``problem`` padded (:func:`pad_measurements`) and placed on ``mesh`` (default: all devices, axis
    ``"obs"``) with its measurements split over the devices."""
    mesh = device_mesh(MEASUREMENT_AXIS) if mesh is None else mesh
    padded = pad_measurements(problem, mesh.size)
    specs = measurement_specs(padded, _axis(mesh))
    shardings = jax.tree_util.tree_map(
        lambda spec: NamedSharding(mesh, spec), specs, is_leaf=lambda leaf: isinstance(leaf, P)
    )
    return jax.device_put(padded, shardings)


@functools.partial(jax.jit, static_argnames=("mesh",))
def sharded_forward(problem: Problem, op: Operator, x: jax.Array, *, mesh: Mesh):
    """``(G x - g, A x + b, delta (c^T x + d))`` of :func:`~dualoutlier_jax.solvers.operators.forward`, each
    device on its own measurements (``x`` replicated; no communication)."""
    axis = _axis(mesh)
    return jax.shard_map(
        forward,
        mesh=mesh,
        in_specs=(measurement_specs(problem, axis), operator_specs(axis), P()),
        out_specs=(P(axis), P(axis), P(axis)),
    )(problem, op, x)


@functools.partial(jax.jit, static_argnames=("mesh",))
def sharded_adjoint(problem: Problem, op: Operator, y: jax.Array, z: jax.Array, w: jax.Array, *, mesh: Mesh):
    """``G^T y + A^T w - delta C^T z`` of :func:`~dualoutlier_jax.solvers.operators.adjoint`: a segment sum
    over each device's measurements, then ``lax.psum`` over the mesh (the result is replicated)."""
    axis = _axis(mesh)

    def local(problem, op, y, z, w):
        return jax.lax.psum(adjoint(problem, op, y, z, w), axis)

    return jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(measurement_specs(problem, axis), operator_specs(axis), P(axis), P(axis), P(axis)),
        out_specs=P(),
    )(problem, op, y, z, w)
