"""PUMA 560 forward dynamics: funnelbot's serial chain against Pinocchio's ABA (not a test).

    python experiments/scripts/bench_chain_pinocchio.py [--repeats N] [--with-criterion]

Both sides compute q̈ for the same 64 states (q, q̇, τ) of the same model (PUMA 560 built in
Pinocchio from its DH table as in tests/python/test_chain.py; funnelbot's `puma560` preset with
friction and rotor inertia off, so both do the same work), with preallocated numpy inputs:

- `pinocchio.aba` called in a tight Python loop;
- `funnelbot.Chain.forward_dynamics` called in the same loop;
- `pinocchio.aba` on a 1-joint model in the same loop: almost all of it is the Python → C++
  call (argument conversion, result array), so subtracting it from the PUMA row estimates ABA's
  own C++ time (an estimate: the 1-joint ABA's own work, tens of ns, is subtracted too);
- with `--with-criterion`, `cargo bench -p funnelbot-env --bench chain -- puma560/forward_dynamics`
  is run first and its median read from criterion's estimates: the Rust call without Python.

Both Python rows include the call overhead of their binding; only the criterion row and the
C++ estimate are the algorithms alone. Every row is the median over `--repeats` repeats of the
per-call time over 64 states × 50 passes, the repeats interleaved (one of each row, then the
next), and each ratio is the median of per-repeat ratios. Build the module with the release
profile first (`make py-release`) or the funnelbot rows measure a debug build.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

import funnelbot

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "python"))
from test_chain import puma_pinocchio, without_friction  # noqa: E402  (the test's own model builder)

STATES = 64
PASSES = 50


def one_joint_model() -> pin.Model:
    model = pin.Model()
    jid = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "j")
    model.appendBodyToJoint(jid, pin.Inertia(1.0, np.array([0.1, 0.0, 0.0]), np.eye(3) * 0.01), pin.SE3.Identity())
    return model


def per_call_ns(fn, states) -> float:
    start = time.perf_counter_ns()
    for _ in range(PASSES):
        for q, v, tau in states:
            fn(q, v, tau)
    return (time.perf_counter_ns() - start) / (PASSES * len(states))


def criterion_median_ns() -> float:
    cmd = ["cargo", "bench", "-p", "funnelbot-env", "--bench", "chain", "--", "puma560/forward_dynamics"]
    subprocess.run(cmd, cwd=ROOT, check=True)
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    est = json.loads((target / "criterion" / "puma560" / "forward_dynamics" / "new" / "estimates.json").read_text())
    return float(est["median"]["point_estimate"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--with-criterion", action="store_true")
    args = ap.parse_args()

    rust_ns = criterion_median_ns() if args.with_criterion else None

    chain = without_friction(funnelbot.Chain.preset("puma560"))
    model = puma_pinocchio()
    data = model.createData()
    tiny = one_joint_model()
    tiny_data = tiny.createData()
    rng = np.random.default_rng(0)
    states = [
        (rng.uniform(-np.pi, np.pi, 6), rng.uniform(-2.0, 2.0, 6), rng.uniform(-20.0, 20.0, 6)) for _ in range(STATES)
    ]
    tiny_states = [(q[:1].copy(), v[:1].copy(), t[:1].copy()) for q, v, t in states]
    for q, v, tau in states:  # same answers before timing anything
        np.testing.assert_allclose(chain.forward_dynamics(q, v, tau), pin.aba(model, data, q, v, tau), rtol=1e-9, atol=1e-9)

    rows: dict[str, list[float]] = {"pinocchio.aba (Python loop)": [], "Chain.forward_dynamics (Python loop)": [],
                                    "pinocchio.aba, 1 joint (Python loop)": []}
    for _ in range(args.repeats):
        rows["pinocchio.aba (Python loop)"].append(per_call_ns(lambda q, v, t: pin.aba(model, data, q, v, t), states))
        rows["Chain.forward_dynamics (Python loop)"].append(per_call_ns(chain.forward_dynamics, states))
        rows["pinocchio.aba, 1 joint (Python loop)"].append(
            per_call_ns(lambda q, v, t: pin.aba(tiny, tiny_data, q, v, t), tiny_states))
    med = {k: statistics.median(v) for k, v in rows.items()}
    aba = rows["pinocchio.aba (Python loop)"]
    ours = rows["Chain.forward_dynamics (Python loop)"]
    overhead = rows["pinocchio.aba, 1 joint (Python loop)"]
    cpp = [a - o for a, o in zip(aba, overhead)]
    print(f"PUMA 560 forward dynamics, {STATES} states x {PASSES} passes, median of {args.repeats} repeats (ns per call)")
    print(f"pinocchio {pin.__version__}, numpy {np.__version__}, Python {sys.version.split()[0]}")
    for k, v in med.items():
        print(f"  {k:42s} {v:9.0f}")
    print(f"  {'pinocchio.aba C++ estimate (PUMA − 1 joint)':42s} {statistics.median(cpp):9.0f}")
    print(f"  ratio Chain / pinocchio (both through Python): {statistics.median([o / a for o, a in zip(ours, aba)]):.2f}")
    if rust_ns is not None:
        print(f"  {'Rust forward_dynamics (criterion median)':42s} {rust_ns:9.0f}")
        print(f"  ratio Rust criterion / pinocchio C++ estimate: {rust_ns / statistics.median(cpp):.2f}")


if __name__ == "__main__":
    main()
