"""Shared plumbing of the single and vector envs: the constructor settings and core construction,
episode draws, action checks."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from funnelbot import _core

MODES = ("residual", "gains", "torque")

OBS_NAMES: list[str] = _core.Core.obs_names()

#: Episode options (keys of `reset(options=...)` and `randomize`) as the Rust core defines them,
#: in the order they are drawn: name -> kind. Kinds: "number", "integer", "per_joint" (two values,
#: drawn per joint) and "shared" (two values, drawn once for both joints).
EPISODE_OPTION_KINDS: dict[str, str] = dict(_core.episode_options())
EPISODE_OPTIONS = tuple(EPISODE_OPTION_KINDS)

#: Default torque scale (N·m per unit action) per mode.
DEFAULT_TORQUE_SCALE = {"residual": 2.0, "gains": 2.0, "torque": 15.0}

#: Episode length of the registered IDs and of the SB3 adapter: 500 agent steps of 10 ms = 5 s.
MAX_EPISODE_STEPS = 500


def config_sources(
    config: Mapping[str, Any] | str | Path | None,
) -> tuple[str | None, str | None]:
    """(TOML text, JSON text) for a config given as a dict or as the path of a TOML file."""
    if config is None:
        return None, None
    if isinstance(config, Mapping):
        return None, json.dumps(dict(config))
    if isinstance(config, (str, Path)):
        return Path(config).read_text(), None
    raise ValueError(f"invalid `config` = {config!r}: expected a dict, a path to a TOML file, or None")


def _finite(name: str, x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"invalid `{name}` = {x!r}: expected a number") from None
    if not math.isfinite(v):
        raise ValueError(f"invalid `{name}` = {x!r}: expected a finite number")
    return v


def check_num_envs(x: Any) -> int:
    """A sub-env count in 1..=MAX_NUM_ENVS, as an int: a huge or non-integer count is a ValueError
    naming `num_envs`, not an abort or an OverflowError of the conversion."""
    whole = isinstance(x, (int, np.integer)) or (isinstance(x, float) and x.is_integer())
    if isinstance(x, bool) or not whole or not 1 <= x <= _core.MAX_NUM_ENVS:
        raise ValueError(f"invalid `num_envs` = {x!r}: expected an integer in 1..={_core.MAX_NUM_ENVS}")
    return int(x)


def check_threads(x: Any, zero_ok: bool = False) -> int:
    """A thread count in 1..=MAX_THREADS (0 too when `zero_ok`: one per core), as an int; the
    check is here so a negative or huge count is a ValueError naming `threads`, not an
    OverflowError of the conversion."""
    lo = 0 if zero_ok else 1
    whole = isinstance(x, (int, np.integer)) or (isinstance(x, float) and x.is_integer())
    if isinstance(x, bool) or not whole or not lo <= x <= _core.MAX_THREADS:
        raise ValueError(f"invalid `threads` = {x!r}: expected an integer in {lo}..={_core.MAX_THREADS}")
    return int(x)


def parse_randomize(randomize: Mapping[str, Any] | None) -> dict[str, tuple[float, float]]:
    """Ranges of domain randomisation: each option is a number (fixed) or (low, high) (uniform)."""
    out: dict[str, tuple[float, float]] = {}
    if randomize is None:
        return out
    if not isinstance(randomize, Mapping):
        raise ValueError(f"invalid `randomize` = {randomize!r}: expected a dict of option -> (low, high)")
    for key, value in randomize.items():
        if key not in EPISODE_OPTIONS:
            _core.check_renamed_option(key)  # a renamed option: a ValueError naming the new name
            raise ValueError(f"unknown randomize option `{key}`; known: {', '.join(EPISODE_OPTIONS)}")
        if isinstance(value, (int, float, np.floating, np.integer)):
            lo = hi = _finite(f"randomize.{key}", value)
        else:
            try:
                lo_raw, hi_raw = value
            except (TypeError, ValueError):
                raise ValueError(f"invalid `randomize.{key}` = {value!r}: expected a number or (low, high)") from None
            lo, hi = _finite(f"randomize.{key}", lo_raw), _finite(f"randomize.{key}", hi_raw)
        if lo > hi:
            raise ValueError(f"invalid `randomize.{key}` = {value!r}: low must be ≤ high")
        out[key] = (lo, hi)
    return out


def parse_options(options: Mapping[str, Any] | None) -> dict[str, Any]:
    """Exact per-episode values from `reset(options=...)` (keys of EPISODE_OPTIONS)."""
    out: dict[str, Any] = {}
    if options is None:
        return out
    if not isinstance(options, Mapping):
        raise ValueError(f"invalid `options` = {options!r}: expected a dict")
    for key, value in options.items():
        if key == "reset_mask":
            continue
        if key not in EPISODE_OPTIONS:
            _core.check_renamed_option(key)  # a renamed option: a ValueError naming the new name
            raise ValueError(f"unknown reset option `{key}`; known: {', '.join(EPISODE_OPTIONS)}, reset_mask")
        kind = EPISODE_OPTION_KINDS[key]
        if kind == "integer":
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"invalid `{key}` = {value!r}: expected an integer ≥ 0")
            out[key] = int(value)
        elif kind in ("per_joint", "shared"):
            arr = np.asarray(value, dtype=object).reshape(-1)
            if arr.size == 1:
                arr = np.array([arr[0], arr[0]], dtype=object)
            if arr.size != 2:
                raise ValueError(f"invalid `{key}` = {value!r}: expected a number or two numbers")
            out[key] = [_finite(key, arr[0]), _finite(key, arr[1])]
        else:
            out[key] = _finite(key, value)
    return out


def draw_episode(
    rng: np.random.Generator, ranges: Mapping[str, tuple[float, float]], options: Mapping[str, Any]
) -> dict[str, Any]:
    """One episode's parameters: the sim seed, then every randomised option in a fixed order.

    All draws happen whatever the options say, so the random stream does not depend on them.
    """
    ep: dict[str, Any] = {"seed": int(rng.integers(0, 2**63 - 1))}
    for key in EPISODE_OPTIONS:
        if key not in ranges:
            continue
        lo, hi = ranges[key]
        kind = EPISODE_OPTION_KINDS[key]
        if kind == "integer":
            ep[key] = int(rng.integers(math.ceil(lo), math.floor(hi) + 1))
            continue
        n = 2 if kind == "per_joint" else 1
        v = rng.uniform(lo, hi, size=n)
        ep[key] = [float(v[0]), float(v[1])] if n == 2 else float(v[0])
    ep.update(options)
    return ep


def parse_bounds(name: str, value: Any) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """Gain bounds as ((lo_1, hi_1), (lo_2, hi_2)): from None, (lo, hi) for both joints, or per joint."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"invalid `{name}` = {value!r}: expected (low, high) or ((low, high), (low, high))") from None
    if arr.shape == (2,):
        arr = np.stack([arr, arr])
    if arr.shape != (2, 2):
        raise ValueError(f"invalid `{name}` = {value!r}: expected (low, high) or ((low, high), (low, high))")
    return ((float(arr[0, 0]), float(arr[0, 1])), (float(arr[1, 0]), float(arr[1, 1])))


@dataclass(frozen=True)
class EnvSettings:
    """The constructor settings shared by `ScorbotEnv`, `ScorbotVecEnv` and `ScorbotSB3VecEnv`.

    Each default is written here once; the env constructors take their keyword defaults from
    `DEFAULT_SETTINGS`, and the native core has no defaults of its own. Meanings, units and
    ranges: the Arguments table of `ScorbotEnv`'s docstring.
    """

    mode: str = "residual"
    preset: str | None = "paper-exp-sine-pcc"
    config: Mapping[str, Any] | str | Path | None = None
    overrides: Sequence[str] = ()
    agent_period: float = 0.01
    episode_duration: float = 5.0
    #: None: `DEFAULT_TORQUE_SCALE[mode]`.
    torque_scale: float | Sequence[float] | None = None
    #: None: [c_0/4, 4 c_0] around the config's gains (gains mode only).
    c_bounds: Any = None
    k_bounds: Any = None
    w_track: float = 1.0
    w_torque: float = 0.01
    w_rate: float = 0.01
    w_breach: float = 10.0
    randomize: Mapping[str, Any] | None = None
    threads: int = 1


DEFAULT_SETTINGS = EnvSettings()


def build_core(num_envs: int, settings: EnvSettings) -> _core.Core:
    """The native core of `num_envs` sub-envs; every setting is checked here or in Rust (ValueError
    naming the argument). `settings.randomize` is the envs' business (`parse_randomize`)."""
    s = settings
    if s.mode not in MODES:
        raise ValueError(f"invalid `mode` = {s.mode!r}: expected one of {', '.join(MODES)}")
    toml_text, json_text = config_sources(s.config)
    torque_scale = DEFAULT_TORQUE_SCALE[s.mode] if s.torque_scale is None else s.torque_scale
    ts = np.broadcast_to(np.asarray(torque_scale, dtype=float), (2,))
    if isinstance(s.overrides, str):
        raise ValueError("invalid `overrides`: expected a list of 'key.path=value' strings, not one string")
    weights = tuple(_finite(n, w) for n, w in
                    (("w_track", s.w_track), ("w_torque", s.w_torque), ("w_rate", s.w_rate),
                     ("w_breach", s.w_breach)))
    return _core.Core(
        int(num_envs),
        s.mode,
        preset=s.preset,
        config_toml=toml_text,
        config_json=json_text,
        overrides=[str(o) for o in s.overrides],
        agent_period=_finite("agent_period", s.agent_period),
        episode_duration=_finite("episode_duration", s.episode_duration),
        torque_scale=(float(ts[0]), float(ts[1])),
        c_bounds=parse_bounds("c_bounds", s.c_bounds),
        k_bounds=parse_bounds("k_bounds", s.k_bounds),
        weights=weights,  # type: ignore[arg-type]
        threads=check_threads(s.threads),
    )


def check_actions(actions: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Actions as float64 of `shape`; wrong shape or non-finite values raise ValueError."""
    try:
        a = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"invalid action {actions!r}: expected numbers of shape {shape}") from None
    if a.shape != shape:
        raise ValueError(f"invalid action shape {a.shape}: expected {shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"invalid action {a.tolist()}: every entry must be finite (the range is [-1, 1])")
    return np.ascontiguousarray(a)
