"""Batches and large problems sharded over every visible device with :mod:`jax.sharding`.

Two kinds of parallelism, both on a 1-D :class:`jax.sharding.Mesh`:

* **A batch of problems**: :func:`shard_batch` pads the batch to a multiple of the device count (copies of its
  first problem, whose results the caller drops) and places every leaf with ``NamedSharding(mesh, P("batch"))``.
  The traced algorithms then run on it unchanged, ``jax.jit(jax.vmap(dualoutlier_jax.l1))(batch)``: XLA
  partitions the vectorised loops over the devices, the members never communicate (the loops' ``while``
  conditions, an ``any`` over the batch, are the only all-reduce), and every problem sees the arithmetic of the
  one-device batch.
* **One problem with many measurements** (known-rotation structure and motion): the measurement
  (observation) axis is split. :func:`shard_measurements` pads it to a multiple of the device count with
  masked measurements and places each per-measurement leaf with ``NamedSharding(mesh, P("obs"))``; ``x``
  and the scalars are replicated. :func:`sharded_forward` and :func:`sharded_adjoint` apply ``K`` and
  ``K^T`` with :func:`jax.shard_map`: the forward map is local (a gather of ``x[cols]``), the transpose is
  a local segment sum followed by ``lax.psum`` over the devices. Handing a sharded problem to
  :meth:`~dualoutlier_jax.solvers.backend.PDHGBackend.solve` runs the whole PDHG loop partitioned by XLA (the same
  segment sums become all-reduces), with ``x`` replicated.

Multi-host (several processes, each with its local devices): call, in every process and before any other JAX
call, ``jax.distributed.initialize(coordinator_address="host0:1234", num_processes=N, process_id=i)`` (on
Cloud TPU and SLURM / Open MPI clusters ``jax.distributed.initialize()`` finds them itself); ``jax.devices()``
then lists the devices of all processes and the meshes built here span them. Every process runs the same
program on the same batch (built from the same seed or file); the outputs come back to every process.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from .problems.fractional import MEASUREMENT_FIELDS, Problem, pad_measurements  # noqa: F401 (re-exported)
from .solvers.operators import Operator, adjoint, forward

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


def shard_batch(problem_batch: Problem, mesh: Mesh | None = None) -> tuple[Problem, int]:
    """``(placed, count)``: the batch (one leading axis of ``count`` problems) padded to a multiple of the mesh size
    with copies of its first problem and placed on ``mesh`` (default: every device, axis ``"batch"``) with the
    batch axis split; the results of members ``count`` and beyond are the copies' (drop them)."""
    if len(problem_batch.batch_shape) != 1:
        raise ValueError(f"problem_batch: expected one batch axis, got batch shape {problem_batch.batch_shape}")
    mesh = device_mesh(BATCH_AXIS) if mesh is None else mesh
    count = problem_batch.batch_shape[0]
    extra = (-count) % mesh.size
    padded = jax.tree_util.tree_map(
        lambda leaf: jnp.concatenate([leaf, jnp.repeat(leaf[:1], extra, axis=0)]) if extra else leaf, problem_batch
    )
    return jax.device_put(padded, NamedSharding(mesh, P(_axis(mesh)))), count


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
