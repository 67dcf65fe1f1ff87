"""Speed of the batched paths on one thread, against another build of funnelbot (not a test).

    .venv/bin/python experiments/scripts/bench_batch.py [--against DIR] [--repeats N] [--quick]

Three rows, each on one thread:

- `rollout_batch`: 256 metrics-only rollouts of `bench-pcc-1khz`, 2 s each, every one perturbed
  (payload, disturbance scale, friction, initial error from its index), in rollouts/s;
- the set-up of one of those rollouts, in µs: the same call with rollouts of one tick (the
  config parsed and resolved, the rollout built, its metrics sent back as JSON and read into the
  `MetricsTable`), the part of the first row that the lanes do not speed up;
- `ScorbotVecEnv` at num_envs = 256, zero actions from a reset, in env-steps/s (an agent step is
  10 control ticks).

With `--against DIR`, DIR is put first on `PYTHONPATH` in every other repeat (a directory holding
another build's `funnelbot` package, e.g. `pip install --target DIR <wheel of another commit>`),
each repeat in a fresh process, the two builds alternating; the ratios (speed-ups of this build)
are medians of the per-repeat ratios of neighbouring runs, so load from other processes hits
both builds alike.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time


def perturbed(n: int) -> list[dict[str, list[str]]]:
    items = []
    for i in range(n):
        u = (i * 0.618034) % 1.0
        items.append(
            {
                "overrides": [
                    f"plant.payload={0.4 * u}",
                    f"disturbance.scale={2.0 * u}",
                    f"plant.perturbation.friction=[{0.5 + u},{1.5 - u}]",
                    f"initial.error=[{0.02 * (u - 0.5)},{-0.02 * (u - 0.5)}]",
                ]
            }
        )
    return items


def measure(scale: float) -> dict[str, float]:
    """One repeat of both rows in this process."""
    import numpy as np

    import funnelbot

    out: dict[str, float] = {}
    items = perturbed(256)
    duration = 2.0 * scale
    overrides = [f"sim.duration={duration}", "sim.log_period=0.0"]
    t0 = time.perf_counter()
    table = funnelbot.rollout_batch(items, preset="bench-pcc-1khz", overrides=overrides, threads=1)
    out["rollout_batch_rollouts_per_s"] = len(items) / (time.perf_counter() - t0)
    out["rollout_batch_ticks"] = float(table.columns["steps"].sum())
    one_tick = ["sim.duration=0.001", "sim.log_period=0.0"]
    t0 = time.perf_counter()
    funnelbot.rollout_batch(items, preset="bench-pcc-1khz", overrides=one_tick, threads=1)
    out["rollout_batch_setup_us"] = (time.perf_counter() - t0) / len(items) * 1e6

    venv = funnelbot.ScorbotVecEnv(num_envs=256, threads=1)
    shape = venv.action_space.shape
    assert shape is not None, "a Box action space"
    actions = np.zeros(shape, dtype=np.float32)
    steps = max(5, int(100 * scale))
    venv.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        venv.step(actions)
    out["vec256_env_steps_per_s"] = steps * 256 / (time.perf_counter() - t0)
    return out


def run_worker(path: str | None, scale: float) -> dict[str, float]:
    env = dict(os.environ)
    if path:
        env["PYTHONPATH"] = os.pathsep.join([path, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    cmd = [sys.executable, __file__, "--worker", "--scale", str(scale)]
    done = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
    out: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--against", help="a directory with another build's funnelbot package, run alternately")
    p.add_argument("--repeats", type=int, default=5, help="repeats per build (the median is reported)")
    p.add_argument("--quick", action="store_true", help="shorter runs (a smoke run, numbers not for BENCHMARKS.md)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--scale", type=float, default=1.0, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        print(json.dumps(measure(args.scale)))
        return
    scale = 0.1 if args.quick else 1.0
    builds: dict[str, str | None] = {"this": None}
    if args.against:
        builds = {"against": args.against, "this": None}
    samples: dict[str, list[dict[str, float]]] = {b: [] for b in builds}
    for _ in range(max(1, args.repeats)):
        for name, path in builds.items():
            samples[name].append(run_worker(path, scale))
    keys = ["rollout_batch_rollouts_per_s", "rollout_batch_setup_us", "vec256_env_steps_per_s"]
    import funnelbot

    lanes = funnelbot.lane_instructions()  # this build's; an older one may not say
    print(f"funnelbot batched paths, one thread, lanes on {lanes}, medians of {args.repeats} alternating repeats")
    for key in keys:
        for name in builds:
            print(f"{key:<32} {name:<8} {statistics.median(s[key] for s in samples[name]):>12,.1f}")
        if args.against:
            pairs = list(zip(samples["this"], samples["against"]))
            # Every ratio is a speed-up of this build: rates this ÷ against, times against ÷ this.
            ratio = statistics.median(b[key] / a[key] if key.endswith("_us") else a[key] / b[key] for a, b in pairs)
            print(f"{key:<32} {'ratio':<8} {ratio:>12.2f}x")
    if args.against:
        same = all(a["rollout_batch_ticks"] == b["rollout_batch_ticks"] for a, b in zip(samples["this"], samples["against"]))
        print(f"same ticks simulated by both builds: {same}")


if __name__ == "__main__":
    main()
