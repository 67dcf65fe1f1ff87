"""Train PPO or SAC on a funnelbot env and compare the policy with the plain base controller.

    .venv/bin/python experiments/scripts/train/train.py --algo ppo --mode residual --steps 200000 --out out/train/ppo

The base controller is `--preset` (default paper-exp-sine-pcc) with the optional TOML layer
`--base-config` over it (e.g. the tuner's out/tune/tuned.toml); reward weights, torque scale and
gains-mode bounds are the env's constructor arguments (defaults: the env's).

Writes to --out: `model.zip`, `learning_curve.png` (episode return vs. env steps, from VecMonitor),
`monitor.csv`, and `eval.md`: on held-out seeds (never used in training), the trained policy
(deterministic) against the base controller of the same config (zero residual / the config's
c, k), and any `--compare-action` constant actions, with the mean RMS applied torque, the number
of funnel breaches and the mean minimum margin min_t(1 − |e|/F).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import funnelbot
from funnelbot.sb3 import ScorbotSB3VecEnv

#: Held-out evaluation seeds start here; training seeds are `--seed + i` (i < n_envs).
EVAL_SEED_BASE = 1_000_000


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", choices=["ppo", "sac"], default="ppo")
    p.add_argument("--mode", choices=["residual", "gains"], default="residual")
    p.add_argument("--steps", type=int, default=100_000, help="total env steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, default=8)
    p.add_argument("--out", type=Path, default=Path("out/train"))
    p.add_argument("--eval-seeds", type=int, default=20, help="held-out episodes in the evaluation")
    p.add_argument("--episode-steps", type=int, default=500, help="agent steps per episode (10 ms each)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("env (base controller and reward; defaults are the env's)")
    g.add_argument("--preset", default="paper-exp-sine-pcc", help="funnelbot preset of the base controller")
    g.add_argument("--base-config", type=Path, default=None, metavar="TOML",
                   help="config layer over --preset, e.g. the tuner's out/tune/tuned.toml")
    g.add_argument("--torque-scale", type=float, default=None,
                   help="N·m per unit action (residual) and the torque penalty's scale (default: the env's, 2.0)")
    g.add_argument("--w-track", type=float, default=1.0, help="weight of −Σ(e/F)²")
    g.add_argument("--w-torque", type=float, default=0.01, help="weight of −Σ mean τ² / torque_scale²")
    g.add_argument("--w-rate", type=float, default=0.01, help="weight of −Σ(a − a_prev)²")
    g.add_argument("--w-breach", type=float, default=10.0, help="penalty on a breach or divergence")
    g.add_argument("--c-bounds", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="gains mode: c ∈ [LO, HI] for both joints (default: the config's c ÷/× 4)")
    g.add_argument("--k-bounds", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="gains mode: k ∈ [LO, HI] for both joints (default: the config's k ÷/× 4)")
    p.add_argument("--compare-action", type=float, nargs="+", action="append", default=[], metavar="A",
                   help="also evaluate this constant action (repeatable), e.g. the best constant gains")
    p.add_argument("--torch-threads", type=int, default=1, help="torch CPU threads (the machine is shared)")
    a = p.parse_args(argv)
    if a.steps < 1 or a.n_envs < 1 or a.eval_seeds < 1 or a.episode_steps < 1 or a.torch_threads < 1:
        p.error("--steps, --n-envs, --eval-seeds, --episode-steps and --torch-threads must be ≥ 1")
    dim = 4 if a.mode == "gains" else 2
    for act in a.compare_action:
        if len(act) != dim or any(not -1.0 <= x <= 1.0 for x in act):
            p.error(f"--compare-action needs {dim} numbers in [-1, 1] in {a.mode} mode, got {act}")
    return a


#: Domain randomisation for training and evaluation (the same distribution; different seeds), in
#: the tuner's box schema: each joint's initial error in [-0.05, 0.05] rad, payload 0-0.3 kg,
#: friction ×0.8-1.2 (log-uniform, as the tuner draws it).
RANDOMIZE = {"initial_error": 0.05, "payload": [0.0, 0.3], "friction_scale": [0.8, 1.2]}


def env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """Constructor arguments of the env (training and evaluation alike)."""
    kw: dict[str, Any] = {
        "mode": args.mode,
        "preset": args.preset,
        "randomize": RANDOMIZE,
        "torque_scale": args.torque_scale,
        "w_track": args.w_track,
        "w_torque": args.w_torque,
        "w_rate": args.w_rate,
        "w_breach": args.w_breach,
    }
    if args.base_config is not None:
        kw["config"] = args.base_config
    if args.mode == "gains":
        kw["c_bounds"] = args.c_bounds
        kw["k_bounds"] = args.k_bounds
    return kw


def evaluate(policy: Any, kwargs: dict[str, Any], seeds: list[int], episode_steps: int) -> dict[str, Any]:
    """Mean RMS torque (N·m, over joints and time), breaches, mean min margin over episodes.

    `policy(obs) -> action`, or None for the base controller (the action that means "no change":
    zero residual, or in gains mode the config's c and k, i.e. bounds lo = hi = the config's).
    `kwargs` are the env's (`env_kwargs`). Per-episode RMS torques are in `"rms_per_episode"`.
    """
    mode = kwargs["mode"]
    if policy is None and mode == "gains":
        import tomllib

        ctrl = tomllib.loads(funnelbot.ScorbotEnv(**kwargs).core.config_toml())["controller"]
        kwargs = {**kwargs, "c_bounds": [(c, c) for c in ctrl["c"]], "k_bounds": [(k, k) for k in ctrl["k"]]}
    rms, breaches, margins, returns = [], 0, [], []
    for s in seeds:
        env = funnelbot.ScorbotEnv(**kwargs)
        obs, _ = env.reset(seed=s)
        dim = env.action_space.shape[0]
        sq, n, margin, ret = 0.0, 0, np.inf, 0.0
        for _ in range(episode_steps):
            a = np.zeros(dim, np.float32) if policy is None else policy(obs)
            obs, r, te, tr, info = env.step(a)
            sq += float(np.mean(info["torque_rms"] ** 2))
            n += 1
            ret += r
            margin = min(margin, float(np.min(-info["constraint_values"])))
            if te or tr:
                breaches += int("breach" in info)
                break
        rms.append(np.sqrt(sq / n))
        margins.append(margin)
        returns.append(ret)
    return {
        "rms_torque": float(np.mean(rms)),
        "breaches": float(breaches),
        "min_margin": float(np.mean(margins)),
        "return": float(np.mean(returns)),
        "rms_per_episode": [float(x) for x in rms],
    }


def eval_table(
    trained: dict[str, Any], base: dict[str, Any], n: int, label: str,
    extra: Sequence[tuple[str, dict[str, Any]]] = (),
) -> str:
    rows = [
        "| controller | mean RMS torque (N·m) | breaches | mean min margin 1 − \\|e\\|/F | mean return |",
        "|---|---|---|---|---|",
    ]
    for name, m in ((f"trained ({label})", trained), ("base controller", base), *extra):
        rows.append(
            f"| {name} | {m['rms_torque']:.4f} | {int(m['breaches'])}/{n} | {m['min_margin']:.4f} | {m['return']:.2f} |"
        )
    wins = sum(t < b for t, b in zip(trained["rms_per_episode"], base["rms_per_episode"]))
    rows.append(f"\nTrained RMS torque below the base controller's in {wins}/{n} episodes.")
    return "\n".join(rows) + "\n"


def learning_curve(monitor_rows: list[tuple[float, float]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=120)
    if monitor_rows:
        x, y = np.array(monitor_rows).T
        ax.plot(x, y, ".", ms=3, alpha=0.4, label="episode return")
        k = max(1, len(y) // 20)
        if len(y) >= k:
            ax.plot(x[k - 1 :], np.convolve(y, np.ones(k) / k, mode="valid"), "-", label=f"mean of {k}")
        ax.legend()
    ax.set_xlabel("env steps")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor

    import torch

    torch.set_num_threads(args.torch_threads)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    kwargs = env_kwargs(args)
    venv = VecMonitor(ScorbotSB3VecEnv(num_envs=args.n_envs, max_episode_steps=args.episode_steps, **kwargs))
    venv.seed(args.seed)
    rows: list[tuple[float, float]] = []

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                if "episode" in info:
                    rows.append((float(self.num_timesteps), float(info["episode"]["r"])))
            return True

    if args.algo == "ppo":
        n_steps = max(8, min(256, args.steps // args.n_envs))
        model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=min(256, n_steps * args.n_envs),
                    seed=args.seed, device="cpu", verbose=0)
    else:
        model = SAC("MlpPolicy", venv, learning_starts=min(1000, args.steps // 4), seed=args.seed,
                    device="cpu", verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.steps, callback=Curve(), progress_bar=not args.no_progress)
    train_s = time.perf_counter() - t0
    model.save(out / "model.zip")
    with open(out / "monitor.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "episode_return"])
        w.writerows(rows)
    label = f"{args.algo.upper()} {args.mode}, {args.steps} steps, seed {args.seed}"
    learning_curve(rows, out / "learning_curve.png", label)

    seeds = [EVAL_SEED_BASE + i for i in range(args.eval_seeds)]

    def policy(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    trained = evaluate(policy, kwargs, seeds, args.episode_steps)
    base = evaluate(None, kwargs, seeds, args.episode_steps)
    extra = []
    for act in args.compare_action:
        const = np.asarray(act, np.float32)
        extra.append((f"constant action {list(act)}", evaluate(lambda _o, c=const: c, kwargs, seeds, args.episode_steps)))
    table = eval_table(trained, base, len(seeds), label, extra)
    env_desc = ", ".join(f"{k}={v}" for k, v in kwargs.items() if k not in ("mode", "randomize") and v is not None)
    header = (
        f"# Evaluation: {label}\n\n{len(seeds)} held-out episodes (seeds {seeds[0]}..{seeds[-1]}), "
        f"{args.episode_steps} steps of 10 ms, randomisation {RANDOMIZE}. Env: {env_desc}. "
        f"Training: {train_s:.0f} s wall, {args.n_envs} envs.\n\n"
    )
    (out / "eval.md").write_text(header + table)
    print(header + table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
