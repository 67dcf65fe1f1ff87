"""pycma driving `funnelbot.rollout_batch` on the tuner's problem, for a side-by-side benchmark
with `cargo run --release --bin tune` (not a test).

    cargo run --release --bin tune                       # writes out/tune/result.json
    .venv/bin/python experiments/scripts/pycma_tune.py --result out/tune/result.json

The problem is read from that result.json: the searched parameters and their bounds, the base
preset and overrides, the margin, and the drawn training scenarios. Each generation is one
`rollout_batch` call (λ candidates × scenarios, in parallel in Rust). Constraint handling: a
rank-preserving Deb-style key (feasible: the objective; infeasible: 1e6 + violation), so the two
optimisers face the same total order. Needs `pip install cma`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import cma  # type: ignore[import-not-found,import-untyped]
import numpy as np

import funnelbot

DEFAULT_BASE = {"pcc": "paper-exp-sine-pcc", "smc": "paper-exp-sine-smc", "fsmc": "paper-exp-sine-fsmc"}


def decode(p: dict, x: float) -> float:
    u = min(max(x / 10.0, 0.0), 1.0)
    return p["lo"] * (p["hi"] / p["lo"]) ** u if p["log"] else p["lo"] + (p["hi"] - p["lo"]) * u


def encode(p: dict, v: float) -> float:
    u = math.log(v / p["lo"]) / math.log(p["hi"] / p["lo"]) if p["log"] else (v - p["lo"]) / (p["hi"] - p["lo"])
    return 10.0 * min(max(u, 0.0), 1.0)


def candidate_overrides(params: list[dict], x: np.ndarray, spec: dict | None) -> list[str]:
    """`controller.k[2]`-style parameters grouped back into whole per-joint arrays."""
    arrays: dict[str, list[float]] = {}
    if spec is not None:  # the PCC's own funnel starts as a copy of the spec funnel
        for key in ("rho0", "rho_inf", "decay"):
            arrays[f"controller.funnel.{key}"] = list(spec[key])
    for p, xi in zip(params, x):
        path, index = p["path"].rstrip("]").split("[")
        arrays.setdefault(path, [0.0, 0.0])[int(index) - 1] = float(decode(p, float(xi)))
    out = ["controller.funnel.kind=symmetric"] if spec is not None else []
    return out + [f"{k}=[{v[0]!r}, {v[1]!r}]" for k, v in arrays.items()]


def scenario_overrides(s: dict, sc: dict) -> list[str]:
    o = [
        f"plant.payload={s['payload']!r}",
        f"plant.perturbation.friction=[{s['friction_scale'][0]!r}, {s['friction_scale'][1]!r}]",
        f"plant.perturbation.mass=[{s['mass_scale'][0]!r}, {s['mass_scale'][1]!r}]",
        f"plant.perturbation.inertia=[{s['inertia_scale'][0]!r}, {s['inertia_scale'][1]!r}]",
        f"disturbance.scale={s['disturbance_scale']!r}",
        f"initial.error=[{s['initial_error'][0]!r}, {s['initial_error'][1]!r}]",
        f"sim.seed={s['seed']}",
    ]
    if s["encoder_noise"] is not None:
        o += [
            "sensor.kind=encoder",
            f"sensor.resolution={sc['encoder_resolution']!r}",
            f"sensor.velocity_cutoff_hz={sc['velocity_cutoff_hz']!r}",
            f"sensor.noise_std={s['encoder_noise']!r}",
        ]
    if s.get("substeps") is not None:
        o.append(f"sim.substeps={s['substeps']}")
    return o


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--result", type=Path, default=Path("out/tune/result.json"))
    ap.add_argument("--budget", type=int, default=None, help="evaluations (default: the tune run's)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()

    r = json.loads(args.result.read_text())
    cfg = r["config"]
    if r["controller"] != "pcc":
        raise SystemExit("this script poses the PCC problem (symmetric spec funnel) only")
    params, margin, sc = r["params"], cfg["margin"], cfg["scenarios"]
    base = cfg.get("base") or DEFAULT_BASE[r["controller"]]
    shared = [*cfg["set"], "sim.log_period=0.0", f"sim.violation_margin={margin!r}", "sim.stop_on_breach=true"]
    spec_cfg = funnelbot.simulate(preset=base, overrides=[*cfg["set"], "sim.duration=0.001"]).config_toml
    import tomllib

    spec = tomllib.loads(spec_cfg)["funnel"]
    scen = [scenario_overrides(s, sc) for s in r["scenarios"]]
    budget = args.budget or cfg["search"]["budget"]
    lam = cfg["search"].get("population") or 12
    x0 = [min(max(encode(p, p["paper"]), 0.5), 9.5) for p in params]

    def evaluate(xs: list[np.ndarray]) -> list[tuple[float, bool]]:
        items = [{"overrides": candidate_overrides(params, x, spec) + so} for x in xs for so in scen]
        rows = funnelbot.rollout_batch(items, preset=base, overrides=shared, threads=args.threads).rows
        out = []
        for i in range(len(xs)):
            ms = rows[i * len(scen) : (i + 1) * len(scen)]
            if any(m["divergence"] is not None for m in ms):
                out.append((math.inf, False))
                continue
            feasible = all(
                m["completed"] and m["breach"] is None and max(m["max_error_ratio"]) < 1.0 - margin for m in ms
            )
            objective = math.sqrt(sum(m["torque_sq_integral"] / max(m["duration"], 1e-300) for m in ms) / len(ms))
            violation = sum(m["violation"] + (0.0 if m["completed"] else 1.0) for m in ms)
            out.append((objective if feasible else 1e6 + violation, feasible))
        return out

    t0 = time.perf_counter()
    es = cma.CMAEvolutionStrategy(
        x0, cfg["search"]["sigma0"], {"bounds": [0, 10], "popsize": lam, "seed": args.seed + 1, "verbose": -9}
    )
    best, evals = math.inf, 0
    while evals + lam <= budget and not es.stop():
        xs = es.ask()
        fs = evaluate(xs)
        evals += len(xs)
        es.tell(xs, [f for f, _ in fs])
        best = min([best] + [f for f, ok in fs if ok])
    wall = time.perf_counter() - t0
    print(f"pycma {cma.__version__} + rollout_batch: best feasible RMS torque {best:.4f} N·m after {evals} evaluations, "
          f"{wall:.1f} s wall on {args.threads} threads")
    print(f"funnelbot tune (this result.json): {r['fitness']['objective']:.4f} N·m after {r['evaluations']} evaluations")


if __name__ == "__main__":
    main()
