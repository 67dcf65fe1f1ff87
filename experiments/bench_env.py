"""Speed of the Python side, measured side by side in one run (not a test).

    .venv/bin/python experiments/bench_env.py [--quick]

Reports, each as the median of 5 repeats:
- single env agent-steps/s through `gymnasium.make` (each agent step = 10 control ticks at 1 kHz);
- `ScorbotVecEnv` agent-steps/s and control ticks/s at num_envs = 64, 256, 1024 (all cores);
- Gymnasium's `SyncVectorEnv` of 8 `ScorbotEnv`s;
- `Reacher-v5` (MuJoCo) single env, when `mujoco` is installed;
- the Rust core's ticks/s on the same cores: `funnelbot.rollout_batch` of metrics-only rollouts of
  the env's own configuration (one call into Rust, no per-step boundary).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium
import numpy as np

import funnelbot

TICKS_PER_STEP = 10  # agent period 10 ms over the 1 kHz loop


def median_rate(fn, repeats: int) -> float:
    rates = []
    for _ in range(repeats):
        n, seconds = fn()
        rates.append(n / seconds)
    return statistics.median(rates)


def single_env(env_id: str, steps: int):
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, dtype=np.float32)

    def run():
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return steps, time.perf_counter() - t0

    return run


def vector_env(num_envs: int, steps: int, threads: int):
    venv = funnelbot.ScorbotVecEnv(num_envs=num_envs, threads=threads)
    venv.reset(seed=0)
    actions = np.zeros(venv.action_space.shape, dtype=np.float32)

    def run():
        venv.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(actions)
        return steps * num_envs, time.perf_counter() - t0

    return run


def sync_vector(num_envs: int, steps: int):
    venv = gymnasium.make_vec("funnelbot/ScorbotResidual-v0", num_envs=num_envs, vectorization_mode="sync")
    actions = np.zeros(venv.action_space.shape, dtype=np.float32)

    def run():
        venv.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(actions)
        return steps * num_envs, time.perf_counter() - t0

    return run


def core(rollouts: int, threads: int):
    # The env's default episode: preset paper-exp-sine-pcc for 5 s, metrics only.
    overrides = ["sim.duration=5.0", "sim.log_period=0.0"]
    ticks = rollouts * 5000

    def run():
        t0 = time.perf_counter()
        funnelbot.rollout_batch(rollouts, preset="paper-exp-sine-pcc", overrides=overrides, threads=threads)
        return ticks, time.perf_counter() - t0

    return run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer steps (a smoke run, numbers not for BENCHMARKS.md)")
    args = p.parse_args()
    scale = 0.1 if args.quick else 1.0
    threads = os.cpu_count() or 1
    reps = 5
    rows: list[tuple[str, str]] = []

    single = median_rate(single_env("funnelbot/ScorbotResidual-v0", int(5000 * scale)), reps)
    rows.append(("single env, gymnasium.make (agent steps/s)", f"{single:,.0f}"))
    reacher = None
    try:
        import mujoco  # noqa: F401

        reacher = median_rate(single_env("Reacher-v5", int(20000 * scale)), reps)
        rows.append(("Reacher-v5 single env (steps/s)", f"{reacher:,.0f}"))
        rows.append(("single env / Reacher-v5", f"{single / reacher:.2f}x"))
    except ImportError:
        rows.append(("Reacher-v5 single env (steps/s)", "not measured: mujoco not installed"))
    sync = median_rate(sync_vector(8, int(1000 * scale)), reps)
    rows.append(("SyncVectorEnv of 8 ScorbotEnv (agent steps/s)", f"{sync:,.0f}"))
    core_rate = median_rate(core(max(8, int(64 * scale)), threads), reps)
    rows.append((f"Rust core, rollout_batch on {threads} threads (ticks/s)", f"{core_rate:,.0f}"))
    for n in (64, 256, 1024):
        rate = median_rate(vector_env(n, max(10, int(200 * scale * 64 / n)), threads), reps)
        ticks = rate * TICKS_PER_STEP
        rows.append((f"ScorbotVecEnv num_envs={n} (agent steps/s | ticks/s | of core)", f"{rate:,.0f} | {ticks:,.0f} | {100 * ticks / core_rate:.0f} %"))

    width = max(len(k) for k, _ in rows)
    print(f"funnelbot env benchmark, {threads} threads, median of {reps}")
    for k, v in rows:
        print(f"{k:<{width}}  {v}")


if __name__ == "__main__":
    main()
