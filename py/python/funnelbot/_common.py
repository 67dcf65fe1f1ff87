"""Shared plumbing of the single and vector envs: the constructor settings and core construction,
episode draws, action checks."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from funnelbot import _core

MODES = ("residual", "gains", "torque")

OBS_NAMES: list[str] = _core.Core.obs_names()

#: Episode options (keys of `reset(options=...)`: the fields of a deviation, exact values) as the
#: Rust core defines them: name -> kind. Kinds: "number", "integer", "per_joint" (one value per
#: joint) and "shared" (one value per joint; a circle or point-to-point reference takes one).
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


def show(x: Any, limit: int = 60) -> str:
    """`repr(x)` for an error message, clipped (a 10**400 or a long list stays readable; an int
    past Python's digit limit has no repr at all)."""
    try:
        text = repr(x)
    except ValueError:
        return f"<{type(x).__name__} too large to print>"
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


def _finite(name: str, x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"invalid `{name}` = {show(x)}: expected a number") from None
    except OverflowError:  # an int beyond f64 (10**400)
        raise ValueError(f"invalid `{name}` = {show(x)}: expected a finite number (beyond the float range)") from None
    if not math.isfinite(v):
        raise ValueError(f"invalid `{name}` = {show(x)}: expected a finite number")
    return v


def check_name(name: str, x: Any) -> str | None:
    """A name (`preset`) or None; anything else is a ValueError naming the argument, not the
    binding's bare TypeError."""
    if x is not None and not isinstance(x, str):
        raise ValueError(f"invalid `{name}` = {show(x)}: expected a name (str) or None")
    return x


def check_count(name: str, x: Any, low: int = 1) -> int:
    """A whole number ≥ `low` (a bool or a float is refused, a huge int is fine here)."""
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < low:
        raise ValueError(f"invalid `{name}` = {show(x)}: expected an integer ≥ {low}")
    return int(x)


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


#: The tuner's default uncertainty box (`Uncertainty::default()`) as JSON: `randomize="default"`.
DEFAULT_BOX_JSON: str = _core.default_box_json()

#: The fields of the Rust `Uncertainty` box (the keys of `randomize=`), in its order.
BOX_FIELDS: tuple[str, ...] = (*json.loads(DEFAULT_BOX_JSON), "substeps")


@dataclass(frozen=True)
class RandomizeBox:
    """A parsed `randomize=`: the Rust uncertainty box every episode's deviation is a point of."""

    #: The box as JSON (keys of `Uncertainty`; a key not given is `Uncertainty::none()`'s).
    json: str
    #: Its varying dimensions in `Uncertainty::dimensions_for(joints)` order (the coordinates of
    #: a draw).
    dimensions: tuple[str, ...]
    #: The keys given; `initial_error` not given keeps the config's own initial error.
    given: frozenset[str]


def _plain(x: Any) -> Any:
    """numpy scalars and arrays as JSON-able Python values (`json.dumps`' `default`)."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not a number: {x!r}")


def parse_randomize(randomize: Mapping[str, Any] | str | None, joints: int = 2) -> RandomizeBox:
    """The box of `randomize=` around an arm of `joints` joints: None (nothing randomised but the
    noise seed), "default" (the tuner's default box) or a dict of `Uncertainty` fields merged
    over `Uncertainty::none()`. Errors (ValueError) name `randomize.<key>`; the checks are the
    Rust box's own."""
    if randomize is None:
        text, given = "{}", frozenset[str]()
    elif isinstance(randomize, str):
        if randomize != "default":
            raise ValueError(f"invalid `randomize` = {randomize!r}: expected None, 'default' or a dict")
        text, given = DEFAULT_BOX_JSON, frozenset(json.loads(DEFAULT_BOX_JSON))
    elif isinstance(randomize, Mapping):
        items: dict[str, str] = {}
        for key, value in randomize.items():
            if not isinstance(key, str):
                raise ValueError(f"invalid `randomize` key {key!r}: expected one of {', '.join(BOX_FIELDS)}")
            try:
                items[key] = json.dumps(value, allow_nan=False, default=_plain)
            except (TypeError, ValueError):
                _core.check_renamed_option(key)  # a renamed key: a ValueError naming the new name
                raise ValueError(
                    f"invalid `randomize.{key}` = {value!r}: expected a number or [lo, hi] of finite numbers"
                ) from None
        # As with `reset(options={"encoder_noise": x})`: encoder noise alone means the default
        # encoder (the box's `encoder_resolution` 0 would keep the config's sensor and ignore it).
        if "encoder_noise" in items and "encoder_resolution" not in items:
            items["encoder_resolution"] = json.dumps(json.loads(DEFAULT_BOX_JSON)["encoder_resolution"])
        text = "{" + ", ".join(f"{json.dumps(k)}: {v}" for k, v in items.items()) + "}"
        given = frozenset(randomize)
    else:
        raise ValueError(
            f"invalid `randomize` = {randomize!r}: expected None, 'default' or a dict of uncertainty-box fields"
        )
    return RandomizeBox(text, tuple(_core.box_dimensions(text, joints)), given)


def parse_options(options: Mapping[str, Any] | None) -> dict[str, Any]:
    """Exact per-episode deviation values from `reset(options=...)` (keys of EPISODE_OPTIONS)."""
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


def draw_episode(rng: np.random.Generator, box: RandomizeBox, options: Mapping[str, Any]) -> dict[str, Any]:
    """One episode's deviation: a point u ~ U[0, 1]^d of the box (d = its dimensions; the noise
    seed is one), mapped by the Rust box (`Uncertainty::at`: the law of the tuner's draws), with
    the exact values of `reset(options=...)` over it.

    The draw happens whatever the options say, so the random stream does not depend on them.
    """
    u = rng.random(len(box.dimensions))
    ep = _core.box_point(box.json, u.tolist())
    if "initial_error" not in box.given:
        ep.pop("initial_error", None)  # not randomised: the config's own initial error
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


_Settings = TypeVar("_Settings", bound="CoreSettings")


@dataclass(frozen=True)
class CoreSettings:
    """The constructor settings every native core takes (`Core`, `ArmCore`), each default written
    here once; `EnvSettings` and `ArmEnvSettings` add their family's preset and own settings."""

    mode: str = "residual"
    #: Each family's own (`EnvSettings`, `ArmEnvSettings`).
    preset: str | None = None
    config: Mapping[str, Any] | str | Path | None = None
    overrides: Sequence[str] = ()
    agent_period: float = 0.01
    episode_duration: float = 5.0
    #: None: `DEFAULT_TORQUE_SCALE[mode]` on every joint.
    torque_scale: float | Sequence[float] | None = None
    #: None: [c_0/4, 4 c_0] around the config's gains (gains mode only).
    c_bounds: Any = None
    k_bounds: Any = None
    w_track: float = 1.0
    w_torque: float = 0.01
    w_rate: float = 0.01
    w_breach: float = 10.0

    @classmethod
    def from_arguments(cls: type[_Settings], arguments: Mapping[str, Any]) -> _Settings:
        """The settings among an env constructor's arguments (its `locals()`): one per field, so
        the constructors do not list the fields a second time."""
        return cls(**{f.name: arguments[f.name] for f in fields(cls)})


@dataclass(frozen=True)
class EnvSettings(CoreSettings):
    """The constructor settings shared by `ScorbotEnv`, `ScorbotVecEnv` and `ScorbotSB3VecEnv`.

    Each default is written once (here or in `CoreSettings`); the env constructors take their
    keyword defaults from `DEFAULT_SETTINGS`, and the native core has no defaults of its own.
    Meanings, units and ranges: the Arguments table of `ScorbotEnv`'s docstring.
    """

    preset: str | None = "paper-exp-sine-pcc"
    randomize: Mapping[str, Any] | str | None = None
    threads: int = 1


DEFAULT_SETTINGS = EnvSettings()


def core_arguments(
    s: CoreSettings,
    threads: int,
    torque_scale: Callable[[float | Sequence[float]], Any],
    bounds: Callable[[str, Any], Any],
) -> dict[str, Any]:
    """The keyword arguments of a native core (`Core`, `ArmCore`) from the settings of
    `CoreSettings` and the family's `threads`, every one checked here or in Rust (ValueError
    naming the argument). `torque_scale` and `bounds` convert the two settings whose shape is the
    family's (two joints or n)."""
    if s.mode not in MODES:
        raise ValueError(f"invalid `mode` = {s.mode!r}: expected one of {', '.join(MODES)}")
    toml_text, json_text = config_sources(s.config)
    ts = torque_scale(DEFAULT_TORQUE_SCALE[s.mode] if s.torque_scale is None else s.torque_scale)
    if isinstance(s.overrides, str):
        raise ValueError("invalid `overrides`: expected a list of 'key.path=value' strings, not one string")
    weights = tuple(_finite(n, w) for n, w in
                    (("w_track", s.w_track), ("w_torque", s.w_torque), ("w_rate", s.w_rate),
                     ("w_breach", s.w_breach)))
    return dict(
        preset=check_name("preset", s.preset),
        config_toml=toml_text,
        config_json=json_text,
        overrides=[str(o) for o in s.overrides],
        agent_period=_finite("agent_period", s.agent_period),
        episode_duration=_finite("episode_duration", s.episode_duration),
        torque_scale=ts,
        c_bounds=bounds("c_bounds", s.c_bounds),
        k_bounds=bounds("k_bounds", s.k_bounds),
        weights=weights,
        threads=check_threads(threads),
    )


def _two_joints(torque_scale: float | Sequence[float]) -> tuple[float, float]:
    ts = np.broadcast_to(np.asarray(torque_scale, dtype=float), (2,))
    return (float(ts[0]), float(ts[1]))


def build_core(num_envs: int, settings: EnvSettings) -> _core.Core:
    """The native core of `num_envs` sub-envs; every setting is checked here or in Rust (ValueError
    naming the argument). `settings.randomize` is the envs' business (`parse_randomize`)."""
    arguments = core_arguments(settings, settings.threads, _two_joints, parse_bounds)
    return _core.Core(int(num_envs), settings.mode, **arguments)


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
