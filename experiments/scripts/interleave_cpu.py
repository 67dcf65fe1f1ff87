#!/usr/bin/env python3
"""Interleaved timing of binaries on one command: each round runs every binary once, in turn,
so a noisy shared machine slows them alike; reports the medians of the child's CPU time (user +
sys, `getrusage`) and wall time, and each binary's speed against the first.

    python3 experiments/scripts/interleave_cpu.py 21 old=BIN_A new=BIN_B -- --preset bench-pcc-1khz
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import time


def main(argv: list[str]) -> None:
    if "--" not in argv or len(argv) < 4:
        sys.exit(__doc__)
    split = argv.index("--")
    n, bins, args = int(argv[1]), [a.split("=", 1) for a in argv[2:split]], argv[split + 1 :]
    cpu: dict[str, list[float]] = {label: [] for label, _ in bins}
    wall: dict[str, list[float]] = {label: [] for label, _ in bins}
    loads = [os.getloadavg()[0]]
    for _ in range(n):
        for label, binary in bins:
            r0, w0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
            subprocess.run([binary, *args], stdout=subprocess.DEVNULL, check=True)
            w1, r1 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu[label].append((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
            wall[label].append(w1 - w0)
        loads.append(os.getloadavg()[0])
    ref = bins[0][0]
    print(f"runs {n} each; load average (1 min) {min(loads):.2f}–{max(loads):.2f}")
    for label, _ in bins:
        mc, mw = statistics.median(cpu[label]), statistics.median(wall[label])
        print(
            f"{label:>10}: CPU median {mc * 1e3:7.2f} ms, wall median {mw * 1e3:7.2f} ms; speed vs {ref}: "
            f"CPU {statistics.median(cpu[ref]) / mc:.3f}, wall {statistics.median(wall[ref]) / mw:.3f}"
        )


if __name__ == "__main__":
    main(sys.argv)
