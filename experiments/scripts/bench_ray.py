"""Cluster efficiency of funnelbot.distributed, measured side by side in one run (not a test).

    make py-release && .venv/bin/python experiments/scripts/bench_ray.py [--rollouts N] [--repeats R]

Starts a real two-node Ray cluster on this machine (`ray.cluster_utils.Cluster`: a head on
127.0.0.2 and a second node on 127.0.0.3, one CPU each, so the two nodes share this machine's
cores as two machines would each bring their own) and stops only that cluster. Workload: N
perturbed `bench-pcc-1khz` rollouts (10 s at 1 kHz, metrics only; mass ×0.8–1.2 per joint, a
sensor seed each). Rows, each the median of R repeats, repeats interleaved row by row so that
load from other processes hits every row alike:

- `in process, 2 threads`: `funnelbot.rollout_batch(threads=2)`, the same cores without Ray;
- `in process, 1 thread`: the one-core speed, for scale;
- `cluster, chunk B`: `funnelbot.distributed.rollout_batch` with B rollouts per task (B = 1, 4,
  16 and the evaluator's own rule max(16, T, ⌈N / (4 · actors)⌉)).

Efficiency = rollouts/s of a row ÷ rollouts/s in process on the same 2 cores (the median of the
per-repeat ratios of rows run one right after the other). Every cluster result is checked equal
to the in-process one.
"""

from __future__ import annotations

import argparse
import functools
import os
import signal
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

import ray  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402

import funnelbot  # noqa: E402
from funnelbot import distributed  # noqa: E402

PRESET = "bench-pcc-1khz"
#: 10 s of the preset's 100 s: the rollout length of the paper's experiments and of a tuning run.
DURATION = "sim.duration=10.0"


def configs(n: int) -> list[dict]:
    rng = np.random.default_rng(11)
    return [
        {
            "overrides": [
                DURATION,
                f"plant.perturbation.mass=[{rng.uniform(0.8, 1.2)}, {rng.uniform(0.8, 1.2)}]",
                f"sim.seed={k}",
            ]
        }
        for k in range(n)
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rollouts", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    batch = configs(args.rollouts)

    # A SIGTERM (a timeout, a kill) unwinds through the `finally` below, so the cluster started
    # here is stopped rather than left running.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 1, "node_ip_address": "127.0.0.2", "include_dashboard": False},
    )
    cluster.add_node(num_cpus=1, node_ip_address="127.0.0.3")
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, _node_ip_address="127.0.0.2")
    try:
        with distributed.RayEvaluator() as ev:
            auto = ev.chunk_for(len(batch))
            reference = funnelbot.rollout_batch(batch, preset=PRESET, threads=2)
            ticks = float(np.sum(reference.columns["steps"]))
            rows: dict[str, Callable[[], funnelbot.MetricsTable]] = {
                "in process, 2 threads": lambda: funnelbot.rollout_batch(batch, preset=PRESET, threads=2),
                "in process, 1 thread": lambda: funnelbot.rollout_batch(batch, preset=PRESET, threads=1),
            }
            for b in (1, 4, 16, auto):
                label = f"cluster, chunk {b}" + (" (auto)" if b == auto else "")
                rows[label] = functools.partial(
                    distributed.rollout_batch, batch, preset=PRESET, chunk_size=b, evaluator=ev
                )
            times: dict[str, list[float]] = {k: [] for k in rows}
            for _ in range(args.repeats):
                for label, run in rows.items():
                    t0 = time.perf_counter()
                    table = run()
                    times[label].append(time.perf_counter() - t0)
                    assert table.rows == reference.rows, f"{label}: results differ from the in-process ones"
            base = times["in process, 2 threads"]
            print(
                f"{len(batch)} rollouts of {PRESET} ({ticks / len(batch):.0f} ticks each), "
                f"median of {args.repeats} repeats; 2 nodes × 1 CPU on {os.cpu_count()} cores"
            )
            print("| row | seconds | rollouts/s | M ticks/s | efficiency vs in process (2 threads) |")
            print("|---|---|---|---|---|")
            for label, ts in times.items():
                med = statistics.median(ts)
                eff = statistics.median(b / t for b, t in zip(base, ts))
                print(f"| {label} | {med:.3f} | {len(batch) / med:.0f} | {ticks / med / 1e6:.2f} | {100 * eff:.0f} % |")
    finally:
        ray.shutdown()
        cluster.shutdown()


if __name__ == "__main__":
    main()
