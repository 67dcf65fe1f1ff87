"""PPO from RLlib on funnelbot's native vector env, on a Ray cluster or on this machine.

    pip install "ray[rllib]==2.61.*" torch funnelbot   # RLlib pins its own gymnasium (1.2.2)
    python experiments/scripts/train/rllib_ppo.py --iterations 20 [--address auto] [--env-runners 2]

Each env runner builds the env by its module-prefixed Gymnasium ID
(`funnelbot:funnelbot/ScorbotResidual-v0`: Gymnasium imports funnelbot on the runner before the
lookup, which the bare ID would not) as one native vector env of `--envs-per-runner` sub-envs
(`gym_env_vectorize_mode="vector_entry_point"`: one Rust call per batch step, not a Python loop
over sub-envs). Prints one JSON line per training iteration (env steps so far, mean return of the
episodes that ended in it, null when none did, seconds) and, at the end, the first and the last
of those means.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

import gymnasium  # noqa: E402
import ray  # noqa: E402
from ray.rllib.algorithms.ppo import PPOConfig  # noqa: E402

ENV_ID = "funnelbot:funnelbot/ScorbotResidual-v0"


def build(args: argparse.Namespace) -> PPOConfig:
    steps = args.env_runners * args.envs_per_runner * args.fragment if args.env_runners else args.envs_per_runner * args.fragment
    return (
        PPOConfig()
        # One rayon thread per runner: Ray sets OMP_NUM_THREADS for a runner, not rayon's count.
        .environment(ENV_ID, env_config={"max_episode_steps": args.episode_steps, "threads": 1})
        .env_runners(
            num_env_runners=args.env_runners,
            num_envs_per_env_runner=args.envs_per_runner,
            gym_env_vectorize_mode=gymnasium.VectorizeMode.VECTOR_ENTRY_POINT,
            rollout_fragment_length=args.fragment,
            num_cpus_per_env_runner=1,
        )
        .training(train_batch_size_per_learner=steps, minibatch_size=min(256, steps), num_epochs=args.epochs, lr=3e-4)
        .learners(num_learners=0)
        .debugging(seed=args.seed)
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--address", default=None, help="a running cluster (auto, host:6379); default: a local one")
    ap.add_argument("--env-runners", type=int, default=1, help="remote env runners (0: sample in the driver)")
    ap.add_argument("--envs-per-runner", type=int, default=64)
    ap.add_argument("--fragment", type=int, default=32, help="steps per sub-env per sample")
    ap.add_argument("--episode-steps", type=int, default=500)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    ray.init(address=args.address)
    try:
        algo = build(args).build_algo()
        returns = []
        for i in range(args.iterations):
            t0 = time.perf_counter()
            result = algo.train()
            runners = result.get("env_runners", {})
            ret = runners.get("episode_return_mean")
            # NaN (or absent) when no episode ended in this iteration.
            ret = None if ret is None or math.isnan(ret) else ret
            if ret is not None:
                returns.append(ret)
            line = {
                "iteration": i + 1,
                "env_steps": result.get("num_env_steps_sampled_lifetime", runners.get("num_env_steps_sampled_lifetime")),
                "episode_return_mean": ret,
                "seconds": round(time.perf_counter() - t0, 2),
            }
            print(json.dumps(line), flush=True)
        ended = {"first_return": returns[0], "last_return": returns[-1]} if returns else {"first_return": None}
        print(json.dumps(ended))
        algo.stop()
    finally:
        ray.shutdown()


if __name__ == "__main__":
    main()
