"""Actor-critic throughput on the thesis task: environment steps per second, training included.

Two ways to run the same A2C (same kernels, same thesis gridworld, the heuristic prior):

- vectorised: `make_train` with 16 seeds x 64 environments, one `jit`, `lax.scan` over
  updates and rollout steps (timed on a second call, after compilation; the first call,
  compilation included, is reported too);
- the vectorised run again with the MLP actor and critic (full mode only);
- Python loop: one seed, one environment, a Python `for` over environment steps calling the
  jitted `rollout_step`, then the jitted `learn` every `num_steps` steps.

Usage:
    python benchmarks/bench_actor_critic.py [--quick] [--out benchmarks/results/actor_critic.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from bcirl.inference import actor_critic as ac
from bcirl.tasks.ltl_experiment import build_experiment

TARGET_STEPS_PER_S = 250_000


def vectorised(experiment, num_updates: int, seeds: int = 16, envs: int = 64,
               network: str = "tabular") -> dict:
    """Time `train` for `seeds x envs` environments over `num_updates` updates."""
    lr = {"actor_lr": 0.003, "critic_lr": 0.003} if network == "mlp" else {}
    config = ac.ActorCriticConfig(num_seeds=seeds, num_envs=envs, num_updates=num_updates,
                                  discount=experiment.discount, network=network, **lr)
    train = ac.make_train(config, experiment.env, experiment.params, experiment.prior)
    start = time.perf_counter()
    jax.block_until_ready(train(jax.random.key(0)))
    first = time.perf_counter() - start
    start = time.perf_counter()
    result = jax.block_until_ready(train(jax.random.key(1)))
    seconds = time.perf_counter() - start
    steps = seeds * envs * num_updates * config.num_steps
    return {"network": network, "seeds": seeds, "envs": envs, "updates": num_updates,
            "rollout_steps": config.num_steps, "env_steps": steps, "seconds": seconds,
            "steps_per_s": steps / seconds, "first_call_s": first,
            "final_success_rate": float(result.metrics.success_rate[:, -1].mean())}


def python_loop(experiment, num_updates: int) -> dict:
    """Time the same algorithm for one environment, stepped from Python."""
    config = ac.ActorCriticConfig(num_seeds=1, num_envs=1, num_updates=num_updates,
                                  discount=experiment.discount)
    kernels = ac.build_kernels(config, experiment.env, experiment.params)
    prior = jnp.asarray(experiment.prior, jnp.float32)
    rollout_step, learn = jax.jit(kernels.rollout_step), jax.jit(kernels.learn)

    def run(key, updates):
        key, sub = jax.random.split(key)
        state = kernels.init(sub, prior)
        for _ in range(updates):
            transitions = []
            for _ in range(config.num_steps):
                key, sub = jax.random.split(key)
                state, transition = rollout_step(sub, state, prior)
                transitions.append(transition)
            stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *transitions)
            state, _ = learn(state, stacked, prior)
        return jax.block_until_ready(state)

    run(jax.random.key(0), 2)  # compile
    start = time.perf_counter()
    run(jax.random.key(1), num_updates)
    seconds = time.perf_counter() - start
    steps = num_updates * config.num_steps
    return {"seeds": 1, "envs": 1, "updates": num_updates, "env_steps": steps,
            "seconds": seconds, "steps_per_s": steps / seconds}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few seconds, for smoke tests")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" /
                                             "actor_critic.json"))
    args = parser.parse_args(argv)
    experiment = build_experiment()
    vec = vectorised(experiment, 20 if args.quick else 2000)
    loop = python_loop(experiment, 10 if args.quick else 300)
    mlp = None if args.quick else vectorised(experiment, 200, network="mlp")
    result = {
        "benchmark": "actor_critic", "quick": args.quick,
        "task": f"{experiment.spec} on the {experiment.layout.shape[0]}x"
                f"{experiment.layout.shape[1]} thesis grid, tabular A2C, heuristic prior",
        "vectorised": vec, "python_loop": loop, "vectorised_mlp": mlp,
        "ratio": vec["steps_per_s"] / loop["steps_per_s"],
        "target_steps_per_s": TARGET_STEPS_PER_S,
        "meets_target": vec["steps_per_s"] > TARGET_STEPS_PER_S,
        "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                    "jax": jax.__version__, "device": str(jax.devices()[0]),
                    "cpus": os.cpu_count()},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"vectorised {vec['seeds']} seeds x {vec['envs']} envs: "
          f"{vec['steps_per_s']:,.0f} env steps/s ({vec['env_steps']:,} steps in "
          f"{vec['seconds']:.2f} s; first call with compilation {vec['first_call_s']:.1f} s)")
    if mlp is not None:
        print(f"vectorised, MLP actor and critic (2 x 64 tanh): {mlp['steps_per_s']:,.0f} "
              "env steps/s")
    print(f"python loop, one env: {loop['steps_per_s']:,.0f} env steps/s")
    print(f"ratio {result['ratio']:,.0f}x; target {TARGET_STEPS_PER_S:,} steps/s "
          f"{'met' if result['meets_target'] else 'NOT met'}")
    return result


if __name__ == "__main__":
    main()
