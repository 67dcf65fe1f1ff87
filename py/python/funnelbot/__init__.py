"""funnelbot: fast rollouts of the Scorbot funnel-control simulator and Gymnasium environments.

- `simulate(preset=..., config=..., overrides=[...])`: one rollout, numpy trajectory + metrics dict
  (the same names as the `simulate` CLI's JSON line).
- `rollout_batch([...])`: many rollouts in parallel (rayon), a metrics table; eight at a time on
  SIMD lanes (`lane_instructions()` says which instructions this CPU gives them).
- Gymnasium IDs `funnelbot/ScorbotResidual-v0`, `funnelbot/ScorbotGains-v0`,
  `funnelbot/ScorbotTorque-v0` (`ScorbotEnv`, vector entry point `ScorbotVecEnv`); where funnelbot
  is not imported first (a Ray worker), `funnelbot:funnelbot/ScorbotResidual-v0`.
- Gymnasium IDs `funnelbot/ArmResidual-v0`, `funnelbot/ArmGains-v0`, `funnelbot/ArmTorque-v0`
  (`ArmEnv`, vector entry point `ArmVecEnv`): any serial arm's loop, spaces sized by its joints.
- `simulate_arm(preset=..., config=..., overrides=[...])`: one rollout of the closed loop of any
  serial arm (1-7 joints; `arm_preset_names()`), metrics dict + numpy trajectory of shape (T, n);
  `rollout_arm_batch([...])`, many of them, eight at a time on the n-joint SIMD lanes.
- `Chain`: a general serial arm (1-7 revolute joints from a preset, a DH or URDF-style config, or
  a URDF file) and its dynamics terms M, C q̇, G, friction, inverse and forward dynamics, energy.
- `funnelbot.distributed` (imported on its own; needs Ray): `tune`, `falsify` and
  `rollout_batch` on a Ray cluster, with the same results as here.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from funnelbot import _core
from funnelbot._core import Chain
from funnelbot._common import MAX_EPISODE_STEPS, EnvSettings, check_name, check_threads, config_sources, show
from funnelbot.arm_env import ArmEnv
from funnelbot.arm_vector import ArmVecEnv
from funnelbot.env import SafetyGymnasiumWrapper, ScorbotEnv
from funnelbot.vector import ScorbotVecEnv

__all__ = [
    "ARM_ENV_IDS",
    "ENV_IDS",
    "ArmEnv",
    "ArmResult",
    "ArmVecEnv",
    "Chain",
    "MAX_EPISODE_STEPS",
    "EnvSettings",
    "MetricsTable",
    "SafetyGymnasiumWrapper",
    "ScorbotEnv",
    "ScorbotVecEnv",
    "SimResult",
    "arm_preset_names",
    "lane_instructions",
    "rollout_arm_batch",
    "rollout_batch",
    "simulate",
    "simulate_arm",
]

ENV_IDS = {
    "funnelbot/ScorbotResidual-v0": "residual",
    "funnelbot/ScorbotGains-v0": "gains",
    "funnelbot/ScorbotTorque-v0": "torque",
}

#: The n-joint arm envs (`ArmEnv`, vector entry point `ArmVecEnv`; default preset puma560-pcc).
ARM_ENV_IDS = {
    "funnelbot/ArmResidual-v0": "residual",
    "funnelbot/ArmGains-v0": "gains",
    "funnelbot/ArmTorque-v0": "torque",
}


@dataclass(frozen=True)
class SimResult:
    """One rollout: `metrics` (dict, CLI names), `trajectory` (name → array; per-joint signals
    have shape (n, 2)) or None when `sim.log_period = 0`, and the resolved config as TOML."""

    metrics: dict[str, Any]
    trajectory: dict[str, np.ndarray] | None
    config_toml: str


def _torque_table(table: Any) -> np.ndarray | None:
    if table is None:
        return None
    arr = np.ascontiguousarray(np.asarray(table, dtype=np.float64))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"torque_table has shape {arr.shape}: expected (n, 3) with columns t, tau1, tau2")
    return arr


def simulate(
    preset: str | None = None,
    config: Mapping[str, Any] | str | Path | None = None,
    overrides: Sequence[str] = (),
    torque_table: Any = None,
) -> SimResult:
    """One rollout of a preset and/or config (dict or TOML path) with `key.path=value` overrides.

    `torque_table` (rows t, τ1, τ2 in s, N·m) feeds an `open_loop` controller. Invalid input raises
    `ValueError` naming the field.
    """
    if isinstance(overrides, str):
        raise ValueError("invalid `overrides`: expected a list of 'key.path=value' strings, not one string")
    check_name("preset", preset)
    toml_text, json_text = config_sources(config)
    metrics, traj, cfg = _core.simulate(
        preset, toml_text, json_text, [str(o) for o in overrides], _torque_table(torque_table)
    )
    trajectory = None
    if traj is not None:
        trajectory = {k: (v if v.ndim == 1 else v.T) for k, v in traj.items()}
    return SimResult(json.loads(metrics), trajectory, cfg)


@dataclass(frozen=True)
class ArmResult:
    """One arm rollout: `metrics` (dict, the names of `simulate --arm`'s JSON line; per-joint
    metrics are lists of n values), `trajectory` or None (with `log=False`), and the resolved
    config as TOML (`simulate_arm(config=...)` of its `tomllib.loads` reruns it).

    `trajectory` maps `t` to an array of shape (T,) (s) and `q`, `qd` (the reference q_d), `e`
    (q − q_d) (rad), `bound` (the spec bound on the side of the error, rad) and `tau` (applied
    torque, N·m) to arrays of shape (T, n), column i being joint i + 1.
    """

    metrics: dict[str, Any]
    trajectory: dict[str, np.ndarray] | None
    config_toml: str


def arm_preset_names() -> list[str]:
    """The built-in arm loops of `simulate_arm(preset=...)`."""
    return _core.arm_preset_names()


def simulate_arm(
    preset: str | None = None,
    config: Mapping[str, Any] | str | Path | None = None,
    overrides: Sequence[str] = (),
    log: bool = True,
) -> ArmResult:
    """One rollout of an n-joint arm's closed loop: a preset (`arm_preset_names()`) and/or an
    `arm.toml` config (a dict of its tables, or the path of the file) merged over it, then
    `key.path=value` overrides (`"controller.k[2]=80"` sets one joint's gain).

    With `log` (default) the trajectory is logged at `sim.log_period`, or every controller
    period when none is set; `log=False` computes the metrics only. The run releases the GIL.
    Invalid input raises `ValueError` naming the field, the value and what is expected.
    """
    if isinstance(overrides, str):
        raise ValueError("invalid `overrides`: expected a list of 'key.path=value' strings, not one string")
    if not isinstance(log, (bool, np.bool_)):
        raise ValueError(f"invalid `log` = {log!r}: expected True or False")
    toml_text, json_text = config_sources(config)
    metrics, traj, cfg = _core.simulate_arm(check_name("preset", preset), toml_text, json_text, [str(o) for o in overrides], bool(log))
    return ArmResult(json.loads(metrics), traj, cfg)


@dataclass(frozen=True)
class MetricsTable:
    """Metrics of a batch: `rows` (one metrics dict per config) and `columns` (name → array over
    the batch; per-joint metrics split into `name_1`, `name_2`, … one per joint of the batch's
    longest arm, NaN for an arm without that joint; `breach_t` NaN where none; for arms
    `joint_limit_hit`)."""

    rows: list[dict[str, Any]]
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.rows)


def _columns(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    # A per-joint metric gets one column per joint of the longest arm in the batch; a row of an
    # arm with fewer joints holds NaN there, so every column has one entry per row.
    joints: dict[str, int] = {}
    for row in rows:
        for k, v in row.items():
            if isinstance(v, list):
                joints[k] = max(joints.get(k, 0), len(v))
    cols: dict[str, list[Any]] = {}
    for row in rows:
        for k, v in row.items():
            if k in ("breach", "divergence", "joint_limit"):
                continue
            if isinstance(v, list):
                for j in range(joints[k]):
                    cols.setdefault(f"{k}_{j + 1}", []).append(v[j] if j < len(v) else np.nan)
            else:
                cols.setdefault(k, []).append(v)
        b = row.get("breach")
        cols.setdefault("breached", []).append(b is not None)
        cols.setdefault("breach_t", []).append(np.nan if b is None else b["t"])
        cols.setdefault("breach_joint", []).append(0 if b is None else b["joint"])
        cols.setdefault("diverged", []).append(row.get("divergence") is not None)
        if "joint_limit" in row:
            cols.setdefault("joint_limit_hit", []).append(row["joint_limit"] is not None)
    return {k: np.asarray(v) for k, v in cols.items()}


def lane_instructions() -> str:
    """The vector instructions `rollout_batch` and `ScorbotVecEnv` run their lanes on here:
    "avx512", "avx2" or "scalar" (detected at run time; the results are the same bits on all)."""
    return _core.lane_instructions()


#: The most rollouts in one `rollout_batch` call (its inputs and results are held in memory).
MAX_BATCH = 1_000_000


def rollout_batch(
    configs: Sequence[Mapping[str, Any]] | int,
    *,
    preset: str | None = None,
    config: Mapping[str, Any] | str | Path | None = None,
    overrides: Sequence[str] = (),
    threads: int = 0,
) -> MetricsTable:
    """Many rollouts in parallel (rayon; `threads=0`: one per core), metrics only.

    Each item of `configs` may hold `preset`, `config` and `overrides` (appended after the shared
    `overrides`); an int n runs n copies of the shared config. Results are in input order and do
    not depend on `threads`.
    """
    batch = _batch_items(configs, preset=preset, config=config, overrides=overrides)
    return _metrics_table(_core.rollout_batch(batch, check_threads(threads, zero_ok=True)))


def rollout_arm_batch(
    configs: Sequence[Mapping[str, Any]] | int,
    *,
    preset: str | None = None,
    config: Mapping[str, Any] | str | Path | None = None,
    overrides: Sequence[str] = (),
    threads: int = 0,
) -> MetricsTable:
    """`rollout_batch` for n-joint arms (`simulate_arm`'s configs: a preset of `arm_preset_names()`
    and/or an `arm.toml`, then overrides), metrics only: eight at a time on the n-joint SIMD lanes,
    the same bits as one `simulate_arm(..., log=False)` each. Results are in input order and do
    not depend on `threads`.
    """
    batch = _batch_items(configs, preset=preset, config=config, overrides=overrides)
    return _metrics_table(_core.rollout_arm_batch(batch, check_threads(threads, zero_ok=True)))


def _batch_items(
    configs: Sequence[Mapping[str, Any]] | int,
    *,
    preset: str | None,
    config: Mapping[str, Any] | str | Path | None,
    overrides: Sequence[str],
) -> list[tuple[str | None, str | None, str | None, list[str]]]:
    """`rollout_batch`'s arguments as the items `_core.rollout_batch` takes (also what
    `funnelbot.distributed.rollout_batch` sends to the nodes)."""
    if isinstance(configs, int) and not isinstance(configs, bool):
        if not 0 <= configs <= MAX_BATCH:
            raise ValueError(f"invalid `configs` = {show(configs)}: expected a list of configs or a count in 0..={MAX_BATCH}")
        items: list[Mapping[str, Any]] = [{}] * configs
    elif isinstance(configs, (str, bytes, Mapping)) or not isinstance(configs, Iterable):
        raise ValueError(f"invalid `configs` = {show(configs)}: expected a list of configs (dicts) or a count")
    else:
        items = list(configs)
    if len(items) > MAX_BATCH:
        raise ValueError(f"invalid `configs`: {len(items)} configs; expected at most {MAX_BATCH}")
    check_name("preset", preset)
    batch = []
    for i, item in enumerate(items):
        if not isinstance(item, Mapping):
            raise ValueError(f"config {i}: {show(item)} is not a dict (keys preset, config, overrides)")
        unknown = set(item) - {"preset", "config", "overrides"}
        if unknown:
            raise ValueError(f"config {i}: unknown keys {sorted(unknown)}; known: preset, config, overrides")
        toml_text, json_text = config_sources(item.get("config", config))
        extra = item.get("overrides", ())
        if isinstance(extra, str):
            raise ValueError(f"config {i}: `overrides` must be a list of strings")
        batch.append(
            (check_name(f"configs[{i}].preset", item.get("preset", preset)), toml_text, json_text, [*map(str, overrides), *map(str, extra)])
        )
    return batch


def _metrics_table(metrics_json: Sequence[str]) -> MetricsTable:
    """The table of a batch's metrics (one JSON text per rollout, in order)."""
    rows = [json.loads(m) for m in metrics_json]
    return MetricsTable(rows, _columns(rows))


def _register() -> None:
    families = (
        (ENV_IDS, "funnelbot.env:ScorbotEnv", "funnelbot.vector:ScorbotVecEnv"),
        (ARM_ENV_IDS, "funnelbot.arm_env:ArmEnv", "funnelbot.arm_vector:ArmVecEnv"),
    )
    for ids, entry_point, vector_entry_point in families:
        for env_id, mode in ids.items():
            if env_id in gymnasium.registry:
                continue
            gymnasium.register(
                id=env_id,
                entry_point=entry_point,
                vector_entry_point=vector_entry_point,
                max_episode_steps=MAX_EPISODE_STEPS,
                kwargs={"mode": mode},
            )


_register()
