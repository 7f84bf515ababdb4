"""Splitting the demonstrations of a problem across devices (`jax.sharding`).

`shard_problem` places the (padded) demonstrations and their mask split along a 1-D device
mesh and the MDP and features replicated; every program of the driver then runs SPMD
(XLA's partitioner splits the per-demonstration work, the `(N, K)` log-likelihood matrix
included, and all-reduces the sums over demonstrations). Nothing else changes: algorithms,
`run` and their compiled-program caches work on the sharded problem as on the plain one.

Each device still runs the soft-Bellman backups in full (they do not depend on the
demonstrations); what is split is the gathering and summing over demonstrations, so the gain
grows with N * T relative to S * A * K. Tested on two CPU devices
(`XLA_FLAGS=--xla_force_host_platform_device_count=2`) against one.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from bcirl.models import InputError

from .base import IRLProblem, padded_leaves

__all__ = ["DEMO_AXIS", "demo_mesh", "shard_problem"]

#: The mesh axis the demonstrations are split along.
DEMO_AXIS = "demos"


def demo_mesh(devices=None) -> Mesh:
    """A 1-D mesh named `DEMO_AXIS` over `devices` (default: all of `jax.devices()`)."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise InputError("demo_mesh needs at least one device")
    return Mesh(np.asarray(devices), (DEMO_AXIS,))


def shard_problem(problem: IRLProblem, mesh: Mesh | None = None) -> IRLProblem:
    """The problem with its demonstrations split over `mesh` (default `demo_mesh()`).

    The demonstrations are padded further (rows of length 0 and mask 0, which weigh nothing)
    until their number divides evenly among the devices.

    Raises:
        InputError: a mesh without the `DEMO_AXIS` axis.
    """
    mesh = demo_mesh() if mesh is None else mesh
    if not isinstance(mesh, Mesh):
        raise InputError(f"mesh must be a jax.sharding.Mesh with an axis named {DEMO_AXIS!r} "
                         f"(e.g. demo_mesh()), got {type(mesh).__name__}")
    if DEMO_AXIS not in mesh.axis_names:
        raise InputError(f"the mesh must have an axis named {DEMO_AXIS!r}, got "
                         f"{mesh.axis_names}")
    devices = mesh.shape[DEMO_AXIS]
    demos = problem.demos
    n, t = np.shape(demos.states)
    extra = -n % devices
    leaves = padded_leaves(demos, n + extra, t)
    mask = np.pad(np.asarray(problem.demo_mask), (0, extra))
    split = NamedSharding(mesh, PartitionSpec(DEMO_AXIS))
    whole = NamedSharding(mesh, PartitionSpec())
    demos = jax.tree.unflatten(jax.tree.structure(demos),
                               [jax.device_put(x, split) for x in leaves])
    mdp, features = jax.device_put((problem.mdp, problem.features), whole)
    return IRLProblem(mdp, features, demos, jax.device_put(mask, split))
