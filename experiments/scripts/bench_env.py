"""Speed of the Python side, measured side by side in one run (not a test).

    .venv/bin/python experiments/scripts/bench_env.py [--quick] [--repeats N]

Every quantity is the median of N repeats (default 7). The repeats of all rows are interleaved
(repeat 1 of every row, then repeat 2, ...), and each ratio is the median of per-repeat ratios of
two rows run one right after the other, so load from other processes on a shared machine hits
both sides of a ratio alike. Rows:

- the single env through `gymnasium.make` (each agent step = 10 control ticks at 1 kHz), and
  `Reacher-v5` (MuJoCo, when `mujoco` is installed) through `gymnasium.make`;
- the single env's ceiling: the scalar Rust core alone on one thread, metrics-only rollouts of
  the env's own configuration (preset `paper-exp-sine-pcc`, 5 s) one `funnelbot.rollout_batch`
  call each (a lone rollout runs on the scalar engine, as the single env does), in ticks/s ÷ 10
  ticks per agent step: the speed of an env whose Python side cost nothing;
- `ScorbotVecEnv` at num_envs = 256 on one thread against the batched core on one thread
  (`rollout_batch` of those rollouts in one call, on SIMD lanes): what the batch step costs
  besides the ticks, without the per-step fork-join across cores;
- Gymnasium's `SyncVectorEnv` of 8 `ScorbotEnv`s;
- `ScorbotVecEnv` at num_envs = 64, 256, 1024 on all cores (one episode of at most 500 steps
  from a reset, the reset not timed), each against the Rust core's ticks/s on the same cores
  measured just before it (`rollout_batch` as above with `threads` = all cores).

Core ticks are counted from the rollouts' metrics (`steps`), and the core's set-up (config
parsing and resolution, once per rollout; not part of an env step) is measured separately, as
rollouts of one tick, and subtracted.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import gymnasium
import numpy as np

import funnelbot

TICKS_PER_STEP = 10  # agent period 10 ms over the 1 kHz loop
CORE_OVERRIDES = ["sim.duration=5.0", "sim.log_period=0.0"]  # the env's default episode
SETUP_OVERRIDES = ["sim.duration=0.001", "sim.log_period=0.0"]  # one tick: set-up only

#: A measurement: returns (count, seconds) for one repeat.
Run = Callable[[], tuple[float, float]]


def zero_action(space: gymnasium.Space[np.ndarray]) -> np.ndarray:
    """The all-zero action of a Box space (the benchmarks step with it)."""
    assert space.shape is not None, "a Box action space"
    return np.zeros(space.shape, dtype=np.float32)


def single_env(env_id: str, steps: int) -> Run:
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    action = zero_action(env.action_space)

    def run() -> tuple[float, float]:
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return steps, time.perf_counter() - t0

    return run


def vector_env(num_envs: int, steps: int, threads: int) -> Run:
    venv = funnelbot.ScorbotVecEnv(num_envs=num_envs, threads=threads)
    actions = zero_action(venv.action_space)

    def run() -> tuple[float, float]:
        venv.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(actions)
        return steps * num_envs, time.perf_counter() - t0

    return run


def sync_vector(num_envs: int, steps: int) -> Run:
    venv = gymnasium.make_vec("funnelbot/ScorbotResidual-v0", num_envs=num_envs, vectorization_mode="sync")
    actions = zero_action(venv.action_space)

    def run() -> tuple[float, float]:
        venv.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(actions)
        return steps * num_envs, time.perf_counter() - t0

    return run


def rollouts(count: int, threads: int, overrides: list[str], one_at_a_time: bool = False) -> Run:
    """`count` metrics-only rollouts of the env's config: (ticks, seconds). Batched on SIMD lanes,
    or with `one_at_a_time` one `rollout_batch` call per rollout (the scalar engine, which is what
    the single env steps)."""

    def run() -> tuple[float, float]:
        t0 = time.perf_counter()
        calls = [1] * count if one_at_a_time else [count]
        ticks = 0.0
        for n in calls:
            table = funnelbot.rollout_batch(n, preset="paper-exp-sine-pcc", overrides=overrides, threads=threads)
            ticks += float(table.columns["steps"].sum())
        return ticks, time.perf_counter() - t0

    return run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer steps (a smoke run, numbers not for BENCHMARKS.md)")
    p.add_argument("--repeats", type=int, default=7, help="repeats per row (the median is reported)")
    args = p.parse_args()
    scale = 0.1 if args.quick else 1.0
    threads = os.cpu_count() or 1
    reps = max(1, args.repeats)

    count = max(2 * threads, int(32 * scale))
    single_count = max(2, int(24 * scale))
    sizes = (64, 256, 1024)
    # One repeat runs these in this order; each ratio pairs rows that run next to each other.
    runs: dict[str, Run] = {}
    reacher_missing = ""
    try:
        # gymnasium's MuJoCo envs import mujoco and imageio: say which one is missing.
        runs["reacher"] = single_env("Reacher-v5", int(5000 * scale))
    except ImportError as e:
        reacher_missing = f"not measured: {e} (pip install mujoco imageio)"
    runs["single"] = single_env("funnelbot/ScorbotResidual-v0", int(10000 * scale))
    runs["scalar1"] = rollouts(single_count, 1, CORE_OVERRIDES, one_at_a_time=True)
    runs["scalar1_setup"] = rollouts(single_count, 1, SETUP_OVERRIDES, one_at_a_time=True)
    runs["core1"] = rollouts(single_count, 1, CORE_OVERRIDES)
    runs["core1_setup"] = rollouts(single_count, 1, SETUP_OVERRIDES)
    runs["vec256_t1"] = vector_env(256, max(5, int(100 * scale)), 1)
    runs["sync8"] = sync_vector(8, int(1000 * scale))
    runs["core_setup"] = rollouts(count, threads, SETUP_OVERRIDES)
    for n in sizes:
        runs[f"core_{n}"] = rollouts(count, threads, CORE_OVERRIDES)
        runs[f"vec{n}"] = vector_env(n, max(5, int(min(500, 65536 // n) * scale)), threads)

    samples: dict[str, list[tuple[float, float]]] = {k: [] for k in runs}
    for _ in range(reps):
        for key, run in runs.items():
            samples[key].append(run())

    def rates(key: str) -> list[float]:
        return [n / s for n, s in samples[key]]

    def core_rates(key: str, setup: str) -> list[float]:
        """Ticks/s with the set-up (median over the repeats) subtracted."""
        ticks_setup, _ = samples[setup][0]
        seconds_setup = statistics.median(s for _, s in samples[setup])
        return [(n - ticks_setup) / (s - seconds_setup) for n, s in samples[key]]

    def ratio(a: list[float], b: list[float]) -> float:
        """Median of the per-repeat ratios a/b (rows measured side by side)."""
        return statistics.median(x / y for x, y in zip(a, b))

    med = statistics.median
    rows: list[tuple[str, str]] = []
    single = rates("single")
    rows.append(("single env, gymnasium.make (agent steps/s)", f"{med(single):,.0f}"))
    if "reacher" in runs:
        reacher = rates("reacher")
        rows.append(("Reacher-v5, gymnasium.make (steps/s)", f"{med(reacher):,.0f}"))
        rows.append(("single env / Reacher-v5", f"{ratio(single, reacher):.2f}x"))
    else:
        rows.append(("Reacher-v5 (steps/s)", reacher_missing))
    ceiling = [r / TICKS_PER_STEP for r in core_rates("scalar1", "scalar1_setup")]
    rows.append(("ceiling: scalar core on 1 thread, ticks/s / 10 (steps/s)", f"{med(ceiling):,.0f}"))
    if "reacher" in runs:
        rows.append(("ceiling / Reacher-v5", f"{ratio(ceiling, reacher):.2f}x"))
    rows.append(("single env / ceiling", f"{100 * ratio(single, ceiling):.0f} %"))
    batched1 = core_rates("core1", "core1_setup")
    rows.append(("batched core (rollout_batch) on 1 thread (ticks/s)", f"{med(batched1):,.0f}"))
    ticks_t1 = [r * TICKS_PER_STEP for r in rates("vec256_t1")]
    rows.append(
        ("ScorbotVecEnv num_envs=256 on 1 thread (ticks/s | of batched core on 1 thread)",
         f"{med(ticks_t1):,.0f} | {100 * ratio(ticks_t1, batched1):.0f} %")
    )
    rows.append(("SyncVectorEnv of 8 ScorbotEnv (agent steps/s)", f"{med(rates('sync8')):,.0f}"))
    for n in sizes:
        core = core_rates(f"core_{n}", "core_setup")
        ticks = [r * TICKS_PER_STEP for r in rates(f"vec{n}")]
        rows.append((f"Rust core, rollout_batch on {threads} threads, next to num_envs={n} (ticks/s)", f"{med(core):,.0f}"))
        rows.append(
            (f"ScorbotVecEnv num_envs={n} (agent steps/s | ticks/s | of core)",
             f"{med(ticks) / TICKS_PER_STEP:,.0f} | {med(ticks):,.0f} | {100 * ratio(ticks, core):.0f} %")
        )

    width = max(len(k) for k, _ in rows)
    print(
        f"funnelbot env benchmark, {threads} threads, lanes on {funnelbot.lane_instructions()}, "
        f"medians of {reps} interleaved repeats (ratios: of paired repeats)"
    )
    for k, v in rows:
        print(f"{k:<{width}}  {v}")


if __name__ == "__main__":
    main()
