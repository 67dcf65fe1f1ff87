"""Scaling of the batched core from one thread to two, interleaved (not a test).

    .venv/bin/python experiments/scripts/bench_threads.py [--repeats N]

`funnelbot.rollout_batch` of the 256 perturbed `bench-pcc-1khz` rollouts of `bench_batch.py`
(2 s each, metrics only), on 1 and then on 2 threads, N times. Each repeat times both thread
counts one right after the other, so load from other processes on a shared machine hits both
alike; the ratio printed is the median of the per-repeat ratios (criterion's rows, by contrast,
run minutes apart). The results do not depend on the thread count (checked here too).
"""

from __future__ import annotations

import argparse
import statistics
import time

from bench_batch import perturbed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=11)
    args = parser.parse_args()
    import funnelbot

    items = perturbed(256)
    overrides = ["sim.duration=2.0", "sim.log_period=0.0"]

    def run(threads: int) -> funnelbot.MetricsTable:
        return funnelbot.rollout_batch(items, preset="bench-pcc-1khz", overrides=overrides, threads=threads)

    reference = run(2).columns["torque_sq_integral"]
    rates: dict[int, list[float]] = {1: [], 2: []}
    ratios = []
    for _ in range(args.repeats):
        seconds = {}
        for threads in (1, 2):
            t0 = time.perf_counter()
            table = run(threads)
            seconds[threads] = time.perf_counter() - t0
            assert (table.columns["torque_sq_integral"] == reference).all(), "results depend on the thread count"
            rates[threads].append(len(items) / seconds[threads])
        ratios.append(seconds[1] / seconds[2])
    lanes = funnelbot.lane_instructions()
    print(f"rollout_batch, 256 rollouts, lanes on {lanes}, medians of {args.repeats} interleaved repeats")
    print(f"1 thread   {statistics.median(rates[1]):8,.0f} rollouts/s")
    print(f"2 threads  {statistics.median(rates[2]):8,.0f} rollouts/s")
    print(f"ratio      {statistics.median(ratios):8.2f}x (per repeat {min(ratios):.2f}–{max(ratios):.2f})")


if __name__ == "__main__":
    main()
