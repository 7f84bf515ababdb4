import atexit
import os
import shutil
import tempfile

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
# The CLI's persistent compilation cache stays off in tests (in-process `cli.main` calls and
# CLI subprocesses alike), so no test writes to the user's cache folder.
os.environ.setdefault("BCIRL_NO_CACHE", "1")
# Instead the run shares one JAX compilation cache of its own, made fresh by the process that
# loads this file first (the xdist controller) and removed when it exits: the workers, the
# CLI subprocesses and the notebook kernels inherit it through the environment, so a program
# compiled by one of them is loaded, not compiled again, by the others. Most of the suite's
# time is compilation of the same fits in several processes. Set before JAX is imported,
# which reads these variables at import.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="bcirl-test-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
# Skip programs that compile in a blink: writing and reading them would cost what they save.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
# Compile with XLA's LLVM back end at optimisation level 1, not the default 2: most of the
# suite's CPU time is compilation of programs that then run for a few iterations, and level 1
# compiles about a quarter faster (tests/test_maxent.py: 37 s -> 27 s of CPU) while the
# longer-running tests gain less (tests/test_em.py with test_base.py: 195 s -> 163 s).
# Only the tests run this way; the benchmarks' figures come from default builds. Appended to
# the caller's flags, and not at all where the caller sets a level of its own.
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    _flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=1"
    os.environ["XLA_FLAGS"] = _flags.strip()

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

# Hypothesis profiles for the fuzz tests (tests/test_fuzz_*.py), which read their example
# counts from the active profile: "ci" (the default, fixed and short, derandomised so a CI
# run is reproducible) and "long" for local hunts: HYPOTHESIS_PROFILE=long pytest -k fuzz.
# Tests with their own @settings keep their example counts.
settings.register_profile("ci", max_examples=40, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", max_examples=2000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def load_benchmark():
    """`load_benchmark("bench_dfa")`: a script of benchmarks/ imported as a module (the
    benchmarks are scripts, not a package)."""
    import importlib.util
    from pathlib import Path

    folder = Path(__file__).resolve().parent.parent / "benchmarks"

    def load(name):
        spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture
def one_line_error(capsys):
    """`one_line_error(argv, command="fit")`: run `bcirl argv` in-process, assert exit 2 with
    exactly one `bcirl COMMAND: error:` line on stderr and no traceback; return that line."""
    from bcirl import cli

    def check(argv, command="fit"):
        status = cli.main(argv)
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert status == 2 and len(lines) == 1, err
        assert lines[0].startswith(f"bcirl {command}: error: ") and "Traceback" not in err
        return lines[0]

    return check


@pytest.fixture
def x64():
    """Run the test with 64-bit JAX types (arrays must be built inside the test)."""
    with jax.enable_x64(True):
        yield


class BlockWorld:
    """The clustering benchmark data of tests/test_em.py and tests/test_svi.py, and DP-EM fits
    on it computed once per session (test_svi starts SVI from them)."""

    scale, horizon, per_expert = 3.0, 60, 20
    seeds = (0, 1, 2, 3, 4)

    def __init__(self):
        self._em = {}

    def data(self, seed, num_experts=3, n=None):
        """`(task, demos, labels)`: n demonstrations per expert (default `per_expert`)."""
        from bcirl.tasks import block_gridworld

        task = block_gridworld(jax.random.key(seed), num_experts, reward_scale=self.scale,
                               horizon=self.horizon)
        demos, labels = task.labelled_demonstrations(jax.random.key(1000 + seed),
                                                     n or self.per_expert)
        return task, demos, labels

    def em(self, seed):
        """`(labels, task, demos, result)` of the default DP-EM fit with key `seed`, without
        the refinement after it: these fixtures test EM's own search (the refinement is
        tested in tests/test_refine.py and measured by benchmarks/heldout_clustering.py; it
        would add 3-20 s a fit here)."""
        if seed not in self._em:
            from bcirl.inference import fit_em

            task, demos, labels = self.data(seed)
            self._em[seed] = (labels, task, demos,
                              fit_em(jax.random.key(seed), task.mdp, task.features, demos,
                                     max_clusters=10, alpha=1.0, prior_scale=self.scale,
                                     refine_rounds=0))
        return self._em[seed]


class SmallEM:
    """The small clustering problem of the quick EM tests and the benchmark smoke tests (4x4
    block world, 2x2 blocks, horizon 8, 12 demonstrations, K = 4, short runs).

    Every test that uses it runs the same EM configuration on the same shapes, so one compiled
    program per process serves them all; they share the xdist group "small_em" so that the
    process is one (an EM program costs about 12 s to compile, its runs well under 1 s).
    `benchmarks/bench_clustering.py --quick` and `heldout_clustering.py --quick` use it too.
    """

    em_kw = dict(max_clusters=4, prior_scale=3.0, restarts=2, max_iterations=10,
                 min_iterations=10, settle_iterations=5)

    @staticmethod
    def data(seed=1, num_experts=2):
        """`(task, demos, labels)`: 12 demonstrations (equal shares of the experts)."""
        from bcirl.tasks import block_gridworld

        task = block_gridworld(jax.random.key(0), num_experts, size=4, block=2,
                               reward_scale=3.0, horizon=8)
        demos, labels = task.labelled_demonstrations(jax.random.key(seed), 12 // num_experts)
        return task, demos, labels


class ThreeBehaviours:
    """The world of the prediction tests (tests/test_predictive.py, tests/test_cli_predict.py):
    a 4x4 grid (S = 16, slip 0.1, horizon 8, starts in the middle four cells), D = 3 features
    (closeness to the NW, NE and SW corners), three behaviours that go to those corners
    (weights 8 e_k) and a fourth, unseen one (weights -6 * 1: the SE corner).

    `posterior` is a fixed synthetic posterior in the common DataTree layout (2 chains x 30
    draws: the true weights plus N(0, 0.3^2) noise, mixing ~ Dirichlet(10, 10, 10)) "fitted"
    on 10 demonstrations of each behaviour, so no test pays for NUTS; `queries` are 10 fresh
    demonstrations of each of the four behaviours (`labels` 0-3). Both modules share the
    xdist group "three_behaviours", so one process compiles each program once for both.
    """

    prior_scale = 5.0
    per = 10  # demonstrations per behaviour and sampler call (one sampler shape)

    def __init__(self):
        import jax.numpy as jnp
        import numpy as np
        from scipy.special import logsumexp

        from bcirl.inference.posterior_tree import posterior_tree
        from bcirl.inference.prediction import PosteriorDraws, draw_log_likelihoods
        from bcirl.models import Demonstrations, Features
        from bcirl.tasks.gridworld import grid_mdp

        self._jnp = jnp
        initial = np.zeros(16)
        initial[[5, 6, 9, 10]] = 0.25  # start in the middle, so behaviours diverge at once
        self.mdp = grid_mdp(4, 4, horizon=8, slip=0.1, initial=initial)
        rows, cols = np.divmod(np.arange(16), 4)
        self.values = np.stack([1 - (np.abs(rows - r) + np.abs(cols - c)) / 6
                                for r, c in ((0, 0), (0, 3), (3, 0))], axis=1)
        self.features = Features.from_state(self.values, 5, ("nw", "ne", "sw"))
        self.true = np.vstack([8.0 * np.eye(3), [[-6.0, -6.0, -6.0]]])
        self.train = Demonstrations.concatenate([self.demos(10 + e, e) for e in range(3)])
        rng = np.random.default_rng(0)
        weights = self.true[:3][None, None] + 0.3 * rng.standard_normal((2, 30, 3, 3))
        mixing = rng.dirichlet([10.0, 10.0, 10.0], size=(2, 30))
        flat = PosteriorDraws(weights.reshape(60, 3, 3), mixing.reshape(60, 3), "mcmc")
        ll = draw_log_likelihoods(self.mdp, self.features, self.train, flat)
        pointwise = logsumexp(np.log(flat.mixing)[:, None] + ll, axis=-1).reshape(2, 30, -1)
        self.posterior = posterior_tree(
            weights=weights, log_likelihood=pointwise, feature_names=self.features.names,
            demos=self.train, inference="mcmc", mixing=mixing,
            attrs={"method": "nuts", "model": "dp"})
        self.queries = Demonstrations.concatenate([self.demos(20 + e, e) for e in range(4)])
        self.labels = np.repeat(np.arange(4), self.per)

    def demos(self, seed, behaviour):
        """`per` soft-optimal demonstrations of a behaviour (0-3) from key `seed`."""
        from bcirl.tasks.gridworld import expert_demonstrations

        reward = self._jnp.asarray(self.values @ self.true[behaviour], self._jnp.float32)
        return expert_demonstrations(jax.random.key(seed), self.mdp, reward, self.per)


@pytest.fixture(scope="session")
def three_behaviours():
    return ThreeBehaviours()


@pytest.fixture(scope="session")
def small_em():
    return SmallEM()


@pytest.fixture(scope="session")
def block_world():
    return BlockWorld()


def pytest_generate_tests(metafunc):
    # `block_seed` runs a test on every seed of the clustering benchmark data.
    if "block_seed" in metafunc.fixturenames:
        metafunc.parametrize("block_seed", BlockWorld.seeds)
