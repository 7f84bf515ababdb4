"""The NUTS sampler of `nuts.fit_nuts`: one module-level `jit` per configuration and shape.

NumPyro's `MCMC` builds and compiles a new program for every `MCMC` object, so every fit
would compile again. Here NumPyro's NUTS kernel is built inside one module-level jitted
function of the (bucketed) `IRLProblem`, the starting points and a frozen `NUTSConfig`:
warmup and sampling are two `lax.scan`s, the chains are `vmap`ped (NumPyro's "vectorized"
chains), and the per-draw exact responsibilities and per-demonstration log-likelihoods are
computed in the same program. A second fit of the same configuration and shapes compiles
nothing; new data, starts and keys are arguments.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P
from numpyro.distributions import constraints
from numpyro.distributions.transforms import biject_to
from numpyro.infer import NUTS
from numpyro.infer.util import potential_energy

from bcirl.models.mixture import (
    bayesian_irl,
    cluster_log_likelihoods,
    cluster_responsibilities,
    dp_mixture_irl,
    log_stick_breaking,
    mixture_irl,
    mixture_log_likelihood,
)

__all__ = ["MODELS", "NUTSConfig", "Draws", "CHAIN_AXIS", "chain_mesh", "sample"]

#: the NumPyro programs `fit_nuts` samples, by name
MODELS = ("bayes", "mixture", "dp")


@dataclasses.dataclass(frozen=True)
class NUTSConfig:
    """Static settings of one sampler program (hashable: the `jit` cache key).

    Attributes:
        model: `"bayes"` (`bayesian_irl`), `"mixture"` (`mixture_irl`, Dirichlet mixing
            with concentration `alpha`) or `"dp"` (`dp_mixture_irl`, truncation
            `num_clusters`).
        num_clusters: K (1 for `"bayes"`).
        alpha, prior_mean, prior_scale, temperature: the model's hyperparameters.
        num_chains, num_warmup, num_samples: C chains, warmup and kept iterations each.
        target_accept_prob, max_tree_depth: NUTS settings.
        progress: report progress to a tqdm bar through a host callback.
        likelihood_scale: power of the likelihood (1: the posterior).
        lapse: the epsilon-Boltzmann lapse of the likelihood (0: none).
        temperature_scale: None: the temperature is fixed; else it is sampled,
            `LogNormal(log temperature, temperature_scale)` (all three programs).
    """

    model: str
    num_clusters: int
    alpha: float
    prior_mean: float
    prior_scale: float
    temperature: float
    num_chains: int
    num_warmup: int
    num_samples: int
    target_accept_prob: float = 0.8
    max_tree_depth: int = 10
    progress: bool = False
    likelihood_scale: float = 1.0
    lapse: float = 0.0
    temperature_scale: float | None = None


class Draws(NamedTuple):
    """What `sample` returns; every array has leading axes `(C, S)` (chains, draws).

    Attributes:
        weights: `(C, S, K, D)`.
        log_mixing: `(C, S, K)` (zeros for one reward).
        temperature: `(C, S)` the temperature of every draw (the fixed one unless inferred).
        responsibilities: `(C, S, N_b, K)` exact responsibilities of every draw.
        log_likelihood: `(C, S, N_b)` marginal log-likelihood of each demonstration.
        diverging, energy, lp, n_steps, acceptance_rate, step_size: `(C, S)` NUTS statistics
            (`lp` is the log joint density in the unconstrained space).
        warmup_divergences: `(C,)` divergent transitions during warmup.
    """

    weights: jax.Array
    log_mixing: jax.Array
    temperature: jax.Array
    responsibilities: jax.Array
    log_likelihood: jax.Array
    diverging: jax.Array
    energy: jax.Array
    lp: jax.Array
    n_steps: jax.Array
    acceptance_rate: jax.Array
    step_size: jax.Array
    warmup_divergences: jax.Array


class _Kept(NamedTuple):
    """The fields of NUTS's `HMCState` kept per draw."""

    z: dict
    diverging: jax.Array
    energy: jax.Array
    potential_energy: jax.Array
    num_steps: jax.Array
    accept_prob: jax.Array
    step_size: jax.Array


def _program(problem, config: NUTSConfig):
    """The NumPyro program of `config.model` on the padded problem; the padding's factor
    terms are multiplied by its `demo_mask` of 0, so they are exactly zero."""
    kw = dict(prior_mean=config.prior_mean, prior_scale=config.prior_scale,
              temperature=config.temperature, lapse=config.lapse,
              temperature_scale=config.temperature_scale,
              likelihood_scale=problem.demo_mask * config.likelihood_scale)
    mdp, features, demos = problem.mdp, problem.features, problem.demos
    if config.model == "bayes":
        return bayesian_irl(mdp, features, demos, **kw)
    if config.model == "mixture":
        return mixture_irl(mdp, features, demos, config.num_clusters,
                           concentration=config.alpha, **kw)
    return dp_mixture_irl(mdp, features, demos, alpha=config.alpha,
                          truncation=config.num_clusters, **kw)


def _transforms(config: NUTSConfig) -> dict:
    """Site -> bijection from the unconstrained space (NumPyro's `biject_to` of each site's
    support, as its potential uses): weights are real; a finite mixture's `mixing` is on the
    simplex; the DP's sticks `beta` in (0, 1); an inferred temperature is positive."""
    sites = {"weights": biject_to(constraints.real)}
    if config.temperature_scale is not None:
        sites["temperature"] = biject_to(constraints.positive)
    if config.model == "mixture":
        sites["mixing"] = biject_to(constraints.simplex)
    elif config.model == "dp" and config.num_clusters > 1:
        sites["beta"] = biject_to(constraints.unit_interval)
    return sites


def _unconstrained_start(centre: dict, spread, key, config: NUTSConfig) -> dict:
    """`(C, ...)` unconstrained starting points: `centre` (constrained values shared by the
    chains) mapped to the unconstrained space plus `spread * Uniform(-1, 1)` noise per chain.

    centre: `{"weights": (K, D), "mixing": (K,)}` (the DP's sticks are derived from the
    mixing; one reward takes `weights[0]`); an inferred temperature starts at its prior
    median, the fixed `config.temperature`.
    """
    values = {"weights": centre["weights"] if config.model != "bayes"
              else centre["weights"][0]}
    if config.temperature_scale is not None:
        values["temperature"] = jnp.asarray(config.temperature, centre["weights"].dtype)
    mixing = centre["mixing"]
    if config.model == "mixture":
        values["mixing"] = mixing
    elif config.model == "dp" and config.num_clusters > 1:
        rest = 1.0 - jnp.concatenate([jnp.zeros(1, mixing.dtype), jnp.cumsum(mixing)[:-2]])
        values["beta"] = jnp.clip(mixing[:-1] / jnp.maximum(rest, 1e-12), 1e-4, 1.0 - 1e-4)
    transforms = _transforms(config)
    keys = jax.random.split(key, len(values))
    start = {}
    for kk, name in zip(keys, sorted(values), strict=True):
        z = transforms[name].inv(values[name])
        start[name] = z + spread * jax.random.uniform(
            kk, (config.num_chains,) + jnp.shape(z), jnp.result_type(z), -1.0, 1.0)
    return start


#: progress bars of running fits, by token (a host callback cannot hold a per-fit object:
#: the compiled program, and its callback, are shared by every fit of one configuration)
_BARS: dict[int, object] = {}
_TOKENS = itertools.count()

#: iterations between progress reports
_PROGRESS_EVERY = 10


def _tick(token, done) -> None:
    bar = _BARS.get(int(token))
    if bar is not None:
        bar.update(int(done) - bar.n)


def open_progress(config: NUTSConfig) -> int:
    """Register a tqdm bar for one fit; returns its token (pass to `sample`)."""
    from tqdm.auto import tqdm

    token = next(_TOKENS)
    _BARS[token] = tqdm(total=config.num_warmup + config.num_samples,
                        desc=f"nuts ({config.num_chains} chains)", leave=False)
    return token


def close_progress(token: int) -> None:
    bar = _BARS.pop(token, None)
    if bar is not None:
        bar.close()


#: The mesh axis that `sample` splits the chains along (`chain_mesh`).
CHAIN_AXIS = "chains"


def chain_mesh(num_chains: int, devices=None) -> Mesh:
    """A 1-D mesh named `CHAIN_AXIS` over as many of `devices` (default all) as divide
    `num_chains` evenly (the largest such count; 1 when none does)."""
    devices = jax.devices() if devices is None else list(devices)
    used = max(d for d in range(1, min(len(devices), num_chains) + 1) if num_chains % d == 0)
    return Mesh(np.asarray(devices[:used]), (CHAIN_AXIS,))


def _run_chains(keys, start, problem, token, config: NUTSConfig) -> _Kept:
    """Warmup then sampling of the chains of `keys (C,)` from `start` (leaves `(C, ...)`),
    vectorized; returns the kept fields, each `(warmup + samples, C, ...)`."""
    model = functools.partial(_program, config=config)
    args = (problem,)

    def potential(z):
        return potential_energy(model, args, {}, z)

    # NUTS on the potential rather than the model: NumPyro's model initialisation would add
    # a search for valid initial values (a while loop over the potential and its gradient)
    # to the program, although the starts are given; it only costs compilation time.
    kernel = NUTS(potential_fn=potential, target_accept_prob=config.target_accept_prob,
                  max_tree_depth=config.max_tree_depth)
    state = kernel.init(keys, config.num_warmup, start)
    total = config.num_warmup + config.num_samples

    def body(current, i):
        current = kernel.sample(current, (), {})
        if config.progress:
            jax.lax.cond((i + 1) % _PROGRESS_EVERY == 0,
                         lambda: jax.debug.callback(_tick, token, i + 1), lambda: None)
        # Only what the result needs is stacked (not momenta, gradients, mass matrices).
        return current, _Kept(current.z, current.diverging, current.energy,
                              current.potential_energy, current.num_steps,
                              current.accept_prob, current.adapt_state.step_size)

    # One scan over warmup and sampling (the adaptation switches off by itself after
    # `num_warmup` steps): one copy of the kernel in the program, not two.
    _, trace = jax.lax.scan(body, state, jnp.arange(total))
    return trace


@functools.partial(jax.jit, static_argnames=("config", "mesh"))
def sample(key, centre, spread, problem, token, *, config: NUTSConfig,
           mesh: Mesh | None = None) -> Draws:
    """Warmup and sampling of `config.num_chains` NUTS chains.

    Args:
        key: PRNG key.
        centre: `{"weights": (K, D), "mixing": (K,)}` constrained start shared by the chains.
        spread: scalar; per-chain uniform noise half-width in the unconstrained space.
        problem: the bucketed `IRLProblem`.
        token: int scalar naming the progress bar (`open_progress`), if `config.progress`.
        config: `NUTSConfig`.
        mesh: None: the chains side by side under `vmap` on one device (NumPyro's
            "vectorized"). A `chain_mesh`: the chains split evenly over its devices
            (`shard_map`; each device runs its own chains vectorized, with no communication
            until the draws are gathered: NumPyro's "parallel"). The keys and starts are
            the same either way, so the draws agree up to rounding (which NUTS trajectories
            amplify over a long warmup: the draws then differ but follow one distribution).

    Returns:
        `Draws`.
    """
    k_start, k_chains = jax.random.split(key)
    start = _unconstrained_start(centre, spread, k_start, config)
    keys = jax.random.split(k_chains, config.num_chains)
    chains = functools.partial(_run_chains, config=config)
    if mesh is not None:
        chains = jax.shard_map(chains, mesh=mesh,
                               in_specs=(P(CHAIN_AXIS), P(CHAIN_AXIS), P(), P()),
                               # NumPyro's kernel is not written for shard_map's varying-
                               # axis checks; every input here is per chain or replicated.
                               out_specs=P(None, CHAIN_AXIS), check_vma=False)
    trace = chains(keys, start, problem, token)
    warm_diverging = trace.diverging[:config.num_warmup]
    chain = jax.tree.map(lambda x: x[config.num_warmup:], trace)
    transforms = _transforms(config)
    constrained = {name: transforms[name](z) for name, z in chain.z.items()}
    weights = constrained["weights"]
    draw_axes = weights.shape[:2]  # (S, C)
    if config.model == "bayes":
        weights = weights[:, :, None]
        log_mixing = jnp.zeros(draw_axes + (1,), weights.dtype)
    elif config.model == "mixture":
        log_mixing = jnp.log(constrained["mixing"])
    else:
        beta = constrained.get("beta", jnp.zeros(draw_axes + (0,), weights.dtype))
        log_mixing = log_stick_breaking(beta)

    temperature = constrained.get(
        "temperature", jnp.full(draw_axes, config.temperature, weights.dtype))

    def evaluate(w, lm, t):
        ll = cluster_log_likelihoods(problem.mdp, problem.features, problem.demos, w,
                                     temperature=t, lapse=config.lapse)
        return cluster_responsibilities(lm, ll), mixture_log_likelihood(lm, ll)

    # lax.map over draws bounds the memory at one (C, N, K) matrix at a time.
    resp, pointwise = jax.lax.map(lambda x: jax.vmap(evaluate)(*x),
                                  (weights, log_mixing, temperature))

    def chains_first(x):
        return jnp.swapaxes(x, 0, 1)

    return Draws(
        weights=chains_first(weights), log_mixing=chains_first(log_mixing),
        temperature=chains_first(temperature),
        responsibilities=chains_first(resp), log_likelihood=chains_first(pointwise),
        diverging=chains_first(chain.diverging), energy=chains_first(chain.energy),
        lp=-chains_first(chain.potential_energy), n_steps=chains_first(chain.num_steps),
        acceptance_rate=chains_first(chain.accept_prob),
        step_size=chains_first(chain.step_size),
        warmup_divergences=jnp.sum(warm_diverging, axis=0))


def tree_depth(n_steps: np.ndarray) -> np.ndarray:
    """NUTS tree depth from the number of leapfrog steps (NumPyro's `HMCState` formula)."""
    return (np.log2(np.maximum(np.asarray(n_steps), 1)).astype(int) + 1).astype(np.int64)
