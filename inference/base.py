"""The algorithm protocol every fit follows, and the one driver that runs them all.

An algorithm is a pair of pure functions over an `IRLProblem` (blackjax's
`SamplingAlgorithm`, optax's `GradientTransformation`):

    init(key, problem) -> State
    step(key, state, problem) -> (State, Info)
    done(state) -> bool scalar          (converged: the driver freezes the state)

`run(algorithm, key, problem, ...)` scans `step` in jitted chunks of `lax.scan`, with a
progress bar and early stopping between chunks. The chunk program is one module-level `jit`
keyed on the algorithm (hashable: its functions are `static_partial`s of module-level
functions over frozen configs) and on the array shapes, so a second fit of the same shapes in
one process compiles nothing, and `max_iterations` is traced (changing it reuses the program).
A batch of keys `(R,)` runs R independent restarts side by side under `vmap`.

An algorithm may name a state field as its `clock` (`Algorithm(..., clock="iteration")`): the
driver keeps that field as one clock shared by all runs (un-batched under `vmap`, advanced
while any run is active), so a step can branch on it with `lax.cond` without the branch
turning into a `select` that evaluates both sides for every run. For a branch on a per-run
condition, `any_run(predicate)` is un-batched: take the branch when any run needs it, and
let each run use its result only where its own predicate holds.

`make_problem` validates the data once and pads the demonstrations to bucketed shapes (N and
T rounded up to 2^k or 3 * 2^(k-1)), so a new data set of a similar size reuses the compiled
programs. Padded demonstrations have length 0 and `demo_mask` 0; every fit (MaxEnt, margin,
EM) weighs demonstrations by the mask.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
import sys
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models.buckets import bucket_size
from bcirl.models.mixture import check_problem

__all__ = [
    "IRLProblem",
    "Algorithm",
    "RunOutput",
    "static_partial",
    "bucket_size",
    "make_problem",
    "run",
    "any_run",
    "as_typed_key",
    "RUNS_AXIS",
    "padded_leaves",
]

#: The `vmap` axis name of the driver's side-by-side runs.
RUNS_AXIS = "runs"


def any_run(predicate: jax.Array) -> jax.Array:
    """Whether `predicate` holds for any of the runs the driver batches (an un-batched bool,
    so `lax.cond` on it stays a branch under `vmap`); outside a batched run, `predicate`."""
    try:
        return jax.lax.psum(jnp.asarray(predicate, jnp.int32), RUNS_AXIS) > 0
    except NameError:  # not inside the driver's vmap over runs
        return predicate


class IRLProblem(NamedTuple):
    """The data of a fit, as one pytree.

    Attributes:
        mdp: the MDP (S states, A actions).
        features: `(S, A, D)` reward features.
        demos: `(N_b, T_b)` demonstrations, padded to bucketed sizes.
        demo_mask: `(N_b,)` float, 1 for a real demonstration and 0 for padding.
    """

    mdp: TabularMDP
    features: Features
    demos: Demonstrations
    demo_mask: jax.Array

    @property
    def num_demos(self) -> jax.Array:
        """Scalar (traced under `jit`): the number of real demonstrations."""
        return jnp.sum(self.demo_mask)


class Algorithm(NamedTuple):
    """`init(key, problem) -> state`, `step(key, state, problem) -> (state, info)` and
    `done(state) -> bool`, all pure. Hashable when built from `static_partial`s, which lets
    the driver cache its compiled programs across fits. `clock` optionally names a scalar
    int field of the state that the step advances by one: batched runs share it."""

    init: Callable[..., Any]
    step: Callable[..., tuple[Any, Any]]
    done: Callable[[Any], jax.Array]
    clock: str | None = None


@dataclasses.dataclass(frozen=True)
class _StaticPartial:
    fn: Callable
    keywords: tuple[tuple[str, Any], ...]

    def __call__(self, *args, **kwargs):
        return self.fn(*args, **dict(self.keywords), **kwargs)


def static_partial(fn: Callable, **keywords) -> Callable:
    """`functools.partial` that hashes and compares by value (`fn` and the keyword values,
    which must be hashable, e.g. frozen config dataclasses), so that two algorithms built
    with equal hyperparameters share one compiled program."""
    for name, value in keywords.items():
        try:
            hash(value)
        except TypeError:
            raise InputError(f"hyperparameter {name!r} must be hashable (a number, string, "
                             f"tuple or frozen dataclass), got {type(value).__name__}") from None
    return _StaticPartial(fn, tuple(sorted(keywords.items())))


def padded_leaves(demos: Demonstrations, num_demos: int, length: int) -> list[np.ndarray]:
    """The `states, actions (num_demos, length)` and `lengths (num_demos,)` int32 NumPy arrays
    of `demos` padded with rows of length 0 (which weigh nothing); rebuild a `Demonstrations`
    from them with `jax.tree.unflatten`, which skips validation of the zero lengths. NumPy,
    not jnp: padding a new input shape eagerly would compile a program."""
    n, t = np.shape(demos.states)
    pad = ((0, num_demos - n), (0, length - t))
    return [np.pad(np.asarray(demos.states), pad).astype(np.int32),
            np.pad(np.asarray(demos.actions), pad).astype(np.int32),
            np.pad(np.asarray(demos.lengths), pad[0]).astype(np.int32)]


def make_problem(mdp: TabularMDP, features: Features, demos: Demonstrations, *,
                 bucket: bool = True, allow_impossible: bool = False,
                 mesh: jax.sharding.Mesh | None = None) -> IRLProblem:
    """Validate the data and pad the demonstrations to bucketed shapes.

    Args:
        mdp, features, demos: the problem; checked with `bcirl.models.check_problem`.
        bucket: pad N and T up to `bucket_size` (T never beyond a finite horizon). False
            keeps the shapes as given.
        allow_impossible: accept demonstrations with moves of probability 0 under the MDP
            (refused by default; see `Demonstrations.check_mdp`).
        mesh: a `jax.sharding.Mesh` with a `"demos"` axis (`sharding.demo_mesh()`): the
            demonstrations are split across its devices (`sharding.shard_problem`).

    Returns:
        An `IRLProblem` whose first `demos.num_demos` rows are the given demonstrations.

    Raises:
        InputError: features or demonstrations that do not fit the MDP.
    """
    check_problem(mdp, features, demos, allow_impossible=allow_impossible)
    n, t = demos.num_demos, demos.max_length
    n_b, t_b = (bucket_size(n), bucket_size(t)) if bucket else (n, t)
    if mdp.horizon is not None:
        t_b = max(t, min(t_b, mdp.horizon))
    mask = np.zeros(n_b, np.float32)
    mask[:n] = 1.0
    if (n_b, t_b) != (n, t):
        # `device_put`, not `jnp.asarray`, which compiles a small program per new shape.
        demos = jax.tree.unflatten(jax.tree.structure(demos),
                                   [jax.device_put(x) for x in padded_leaves(demos, n_b, t_b)])
    problem = IRLProblem(mdp, features, demos,
                         jax.device_put(mask.astype(jnp.result_type(float))))
    if mesh is None:
        return problem
    from .sharding import shard_problem  # sharding builds on this module

    return shard_problem(problem, mesh)


class RunOutput(NamedTuple):
    """What `run` returns.

    Attributes:
        state: the final state (leading axis R for a batch of R keys).
        info: infos stacked over the steps run, `(steps, ...)` or `(steps, R, ...)`.
        active: `(steps,)` or `(steps, R)` bool, whether each run was still stepping.
        iterations: `(R,)` (or scalar) int, steps each run took before it was done.
    """

    state: Any
    info: Any
    active: np.ndarray
    iterations: np.ndarray


def _clock_axes(state, axis, clock: str | None):
    """vmap axes for a state: `axis` everywhere except the shared clock field (None)."""
    axes = jax.tree.map(lambda _: axis, state)
    if clock is not None:
        axes = axes._replace(**{clock: None})
    return axes


def _share_clock(state, clock: str | None):
    if clock is not None:
        state = state._replace(**{clock: getattr(state, clock)[0]})
    return state


def _strong(state):
    """The state with every weak-typed leaf made strong (its own dtype, explicitly). Optimiser
    states start with weak-typed scalars (optax's line-search info) that a step returns
    strong; left weak, the second chunk would see new input types and compile again."""
    return jax.tree.map(lambda x: jax.lax.convert_element_type(x, jnp.result_type(x))
                        if getattr(x, "weak_type", False) else x, state)


@functools.partial(jax.jit, static_argnames=("algorithm", "batched"))
def _init(algorithm: Algorithm, keys, problem, *, batched: bool):
    if not batched:
        return _strong(algorithm.init(keys, problem))
    return _strong(_share_clock(jax.vmap(algorithm.init, in_axes=(0, None),
                                         axis_name=RUNS_AXIS)(keys, problem), algorithm.clock))


_strengthen = jax.jit(_strong)


@functools.partial(jax.jit, static_argnames=("algorithm", "chunk", "batched"))
def _run_chunk(algorithm: Algorithm, keys, state, problem, start, stop, *, chunk: int,
               batched: bool):
    step, done = algorithm.step, algorithm.done
    fold = jax.random.fold_in
    axes = _clock_axes(state, 0, algorithm.clock)
    if batched:
        step = jax.vmap(step, in_axes=(0, axes, None), out_axes=(axes, 0),
                        axis_name=RUNS_AXIS)
        done = jax.vmap(done, in_axes=(axes,))
        fold = jax.vmap(jax.random.fold_in, in_axes=(0, None))

    def body(current, i):
        it = start + i
        new, info = step(fold(keys, it), current, problem)
        active = (it < stop) & ~done(current)

        def keep(old, nxt):
            mask = jnp.reshape(active, active.shape + (1,) * (nxt.ndim - active.ndim))
            return jnp.where(mask, nxt, old)

        if batched:
            # The shared clock advances while any run is active, like a single run's would.
            kept = jax.tree.map(lambda a, o, n: jnp.where(jnp.any(active), n, o) if a is None
                                else keep(o, n), axes, current, new,
                                is_leaf=lambda x: x is None)
        else:
            kept = jax.tree.map(keep, current, new)
        return kept, (info, active)

    return jax.lax.scan(body, state, jnp.arange(chunk))


@functools.partial(jax.jit, static_argnames=("algorithm", "batched"))
def _all_done(algorithm: Algorithm, state, *, batched: bool):
    if batched:
        axes = _clock_axes(state, 0, algorithm.clock)
        return jnp.all(jax.vmap(algorithm.done, in_axes=(axes,))(state))
    return algorithm.done(state)


def as_typed_key(key) -> jax.Array:
    """A typed PRNG key (array): `jax.random.key(...)` keys pass through; raw `uint32` keys
    of the old `jax.random.PRNGKey` kind, `(2,)` or `(R, 2)`, are wrapped."""
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        return key
    if key.dtype == jnp.uint32 and key.ndim >= 1 and key.shape[-1] == 2:
        return jax.random.wrap_key_data(key)
    raise InputError(f"key must be a PRNG key from jax.random.key (or jax.random.PRNGKey), "
                     f"got an array of dtype {key.dtype} and shape {key.shape}")


def run(
    algorithm: Algorithm,
    key: jax.Array,
    problem: IRLProblem,
    *,
    max_iterations: int,
    state: Any = None,
    first_iteration: int = 0,
    chunk: int = 10,
    progress: bool | None = None,
    description: str = "fit",
    metric: Callable[[Any], float] | None = None,
) -> RunOutput:
    """Run `algorithm` to convergence or `max_iterations` steps.

    Args:
        algorithm: the `Algorithm` (hashable, so its compiled chunks are reused).
        key: PRNG key, or `(R,)` keys for R independent runs side by side under `vmap` (the
            state and infos then have a leading run axis). With `k_init, k_step =
            split(key)`, the start is `init(k_init, problem)` and step i uses
            `fold_in(k_step, i)`.
        problem: the `IRLProblem` (traced: new data of the same shapes compile nothing).
        max_iterations: cap on steps per run (traced).
        state: a start (from `algorithm.init`, batched for R runs); default: `init`.
        first_iteration: index of the first step (to continue a run with the same keys).
        chunk: steps per compiled `lax.scan` (static), and between convergence checks; a
            last chunk that passes `max_iterations` computes and discards the extra steps.
        progress: tqdm bar (default: when stderr is a terminal).
        description: bar label.
        metric: `info -> float` shown on the bar (the last step's info of a chunk).

    Returns:
        `RunOutput`.

    Raises:
        InputError: `max_iterations < 1`, `chunk < 1`, or a key batch of more than one axis.
    """
    for name, value, low in (("max_iterations", max_iterations, 1), ("chunk", chunk, 1),
                             ("first_iteration", first_iteration, 0)):
        if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < low:
            raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
    key = as_typed_key(key)
    batched = jnp.ndim(key) == 1
    if jnp.ndim(key) > 1:
        raise InputError(f"key must be one PRNG key or a (R,) batch of keys, got shape "
                         f"{jnp.shape(key)}")
    k_init, k_run = (jax.vmap(jax.random.split, out_axes=1)(key) if batched
                     else jax.random.split(key))
    if state is None:
        state = _init(algorithm, k_init, problem, batched=batched)
    else:  # Python scalars and weak-typed leaves would each recompile the second chunk
        state = _strengthen(state)
    if progress is None:
        progress = sys.stderr.isatty()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=int(max_iterations), desc=description, leave=False)
    # Not clipped to max_iterations: the chunk length is static, the cap is traced, so runs
    # of any cap share one program (steps past the cap are computed and discarded).
    chunk = int(chunk)
    stop = jnp.asarray(int(first_iteration) + int(max_iterations))
    infos, actives, done = [], [], 0
    try:
        while done < max_iterations:
            state, (info, active) = _run_chunk(algorithm, k_run, state, problem,
                                               jnp.asarray(int(first_iteration) + done), stop,
                                               chunk=chunk, batched=batched)
            infos.append(info)
            actives.append(active)
            done += chunk
            if bar is not None:
                bar.update(min(done, int(max_iterations)) - bar.n)
                if metric is not None:
                    last = jax.tree.map(lambda x: x[-1], info)
                    bar.set_postfix(value=f"{metric(last):.4g}")
            if not bool(np.any(np.asarray(active)[-1])):
                break
            if bool(_all_done(algorithm, state, batched=batched)):
                break
    finally:
        if bar is not None:
            bar.close()
    steps = min(done, int(max_iterations))
    info = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:steps],
                        *infos)
    active = np.concatenate([np.asarray(a) for a in actives])[:steps]
    return RunOutput(state, info, active, active.sum(axis=0))
