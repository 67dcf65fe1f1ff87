"""`ArmEnv`: the Gymnasium env of any serial arm's closed loop, around the Rust core
(`funnelbot._core.ArmCore`)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from funnelbot import _core
from funnelbot._common import (
    CoreSettings,
    RandomizeBox,
    _finite,
    check_actions,
    core_arguments,
    parse_randomize,
    show,
)

OBS_LIMIT = float(_core.ArmCore.obs_limit())

#: The most a sim seed drawn from the env's generator can be (they are u64 in Rust; 2^63 keeps
#: numpy's integer draw in int64).
SEED_BOUND = 2**63


@dataclass(frozen=True)
class ArmEnvSettings(CoreSettings):
    """The constructor settings shared by `ArmEnv` and `ArmVecEnv`; each default is written once
    (here or in `CoreSettings`), and the native core has none of its own. Meanings, units and
    ranges: the Arguments table of `ArmEnv`'s docstring."""

    preset: str | None = "puma560-pcc"
    randomize: Mapping[str, Any] | str | None = None
    threads: int = 1


DEFAULT_ARM_SETTINGS = ArmEnvSettings()
_D = DEFAULT_ARM_SETTINGS


def _joint_values(name: str, value: Any) -> list[float]:
    """A number or a 1-D sequence of numbers (one per joint), as a list; the core checks the count."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"invalid `{name}` = {show(value)}: expected a number or one number per joint") from None
    if arr.ndim > 1 or arr.size == 0:
        raise ValueError(f"invalid `{name}` = {show(value)}: expected a number or one number per joint")
    return [float(x) for x in arr.reshape(-1)]


def _bounds(name: str, value: Any) -> list[tuple[float, float]] | None:
    """Gain bounds as a list of (lo, hi): from None, (lo, hi) for every joint, or one pair per joint."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"invalid `{name}` = {show(value)}: expected (low, high) or one (low, high) per joint") from None
    if arr.shape == (2,):
        arr = arr.reshape(1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] == 0:
        raise ValueError(f"invalid `{name}` = {show(value)}: expected (low, high) or one (low, high) per joint")
    return [(float(lo), float(hi)) for lo, hi in arr]


def _torque_scale(value: float | Sequence[float]) -> list[float]:
    return _joint_values("torque_scale", value)


def build_arm_core(num_envs: int, settings: ArmEnvSettings) -> _core.ArmCore:
    """The native core of `num_envs` sub-envs; every setting is checked here or in Rust
    (ValueError naming the argument)."""
    arguments = core_arguments(settings, settings.threads, _torque_scale, _bounds)
    return _core.ArmCore(int(num_envs), settings.mode, **arguments)


def parse_arm_options(options: Mapping[str, Any] | None) -> list[float] | None:
    """The initial error of `reset(options={"initial_error": ...})` (rad; one value or one per
    joint), or None; any other key (but a vector env's `reset_mask`) is a ValueError."""
    if options is None:
        return None
    if not isinstance(options, Mapping):
        raise ValueError(f"invalid `options` = {show(options)}: expected a dict")
    unknown = set(options) - {"initial_error", "reset_mask"}
    if unknown:
        raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: initial_error, reset_mask")
    if "initial_error" not in options:
        return None
    values = _joint_values("initial_error", options["initial_error"])
    for v in values:
        _finite("initial_error", v)
    return values


def draw_seed(rng: np.random.Generator) -> int:
    """One episode's sim seed (sensor and disturbance noise), drawn from the env's generator."""
    return int(rng.integers(0, SEED_BOUND))


def draw_arm_episode(rng: np.random.Generator, box: RandomizeBox, n_joints: int) -> tuple[int, str, dict[str, Any]]:
    """One episode of a randomised arm env: a point u ~ U[0, 1]^d of the box (d = its
    dimensions for n joints; the noise seed is one), mapped by the Rust box
    (`Uncertainty::at_arm`: the law of the tuner's draws and of the 2-link envs). Returns the
    sim seed, the deviation's JSON for `ArmCore.reset` and the deviation as a dict
    (`info["episode_params"]`). An `initial_error` the box does not name is not randomised: the
    config's own is kept."""
    u = rng.random(len(box.dimensions))
    params = json.loads(_core.arm_box_point(box.json, n_joints, u.tolist()))
    if "initial_error" not in box.given:
        params["initial_error"] = None
    return int(params["seed"]), json.dumps(params), params


def reset_arm_cores(
    core: _core.ArmCore,
    mask: np.ndarray,
    rngs: Sequence[np.random.Generator],
    box: RandomizeBox | None,
    obs: np.ndarray,
    initial_error: list[float] | None,
) -> list[dict[str, Any]]:
    """Reset the masked sub-envs of `core`, sub-env i from `rngs[i]`: its sim seed alone
    (`box` None) or a point of the box; returns each sub-env's reset info (empty where
    unmasked)."""
    n = len(mask)
    seeds, deviations, infos = [0] * n, [None] * n, [{} for _ in range(n)]
    for i in np.flatnonzero(mask):
        if box is None:
            seeds[i] = draw_seed(rngs[i])
            infos[i] = {"sim_seed": seeds[i]}
        else:
            seeds[i], deviations[i], params = draw_arm_episode(rngs[i], box, core.n_joints)
            infos[i] = {"sim_seed": seeds[i], "episode_params": params}
    core.reset(mask, seeds, obs, initial_error, None if box is None else deviations)
    return infos


class ArmEnv(gym.Env[np.ndarray, np.ndarray]):
    r"""Any serial arm (1 to 7 revolute joints) under its decentralised controller and a
    prescribed-performance funnel per joint, stepped at the agent's period.

    ## Description
    The closed loop of `funnelbot.simulate_arm` (an `arm.toml`: a chain from a preset or a
    `[chain]` table, PCC/SMC/FSMC on every joint, funnels, references, actuators, sensors,
    disturbances; sampled at `sim.sample_period`, RK4 substeps) must keep each joint's error
    e_i = q_i − q_d,i inside its funnel |e_i| < F_i(t). The agent acts every `agent_period`
    (10 ms = 10 ticks at 1 kHz) and its action is held in between. With n joints (`env.n_joints`),
    three modes (IDs):

    - `funnelbot/ArmResidual-v0` (`mode="residual"`): τ = u_ctrl + a ⊙ torque_scale, a bounded
      residual torque added to every joint controller's command.
    - `funnelbot/ArmGains-v0` (`mode="gains"`, PCC configs only): the agent schedules every
      joint's PCC gains c_i and k_i on a log scale within their bounds,
      g = lo · (hi/lo)^{(a+1)/2}, from the step's first tick (adaptive states kept).
    - `funnelbot/ArmTorque-v0` (`mode="torque"`): the controllers are off and the agent commands
      the joint torque τ = a ⊙ torque_scale directly.

    ## Action Space
    Clipped to [−1, 1]; NaN or a wrong shape raises `ValueError`.
    Residual/torque: `Box(-1, 1, (n,), float32)`, one entry per joint, N·m = a · torque_scale.
    Gains: `Box(-1, 1, (2n,), float32)` = (a_c,1..a_c,n, a_k,1..a_k,n); a = −1 is the lower bound,
    +1 the upper, 0 the geometric mean.

    ## Observation Space
    `Box(-5, 5, (5n + 1,), float32)`, every entry clipped to ±5; names in `env.obs_names`
    (five signals per joint, then `time_fraction`). Signals are *measured*: the measurement
    the controllers read at the step's last tick (through the configured sensor; taken at
    t − T_s, with the reference and funnel at that instant); the reset observation is the true
    initial state at t = 0. F is the spec funnel on the side of the error, ρ0 its largest initial
    width.

    | index | name | meaning | unit before scaling |
    |---|---|---|---|
    | 0 .. n−1 | e_over_f_i | e_i / F_i(t) (|·| < 1 inside the funnel) | rad / rad |
    | n .. 2n−1 | de_scaled_i | 0.1 s · (q̇_i − q̇_d,i) / F_i | (rad/s) / rad |
    | 2n .. 3n−1 | qd_scaled_i | q_d,i / π | rad |
    | 3n .. 4n−1 | dqd_scaled_i | q̇_d,i / 10 | rad/s |
    | 4n .. 5n−1 | f_scaled_i | F_i(t) / ρ0_i | rad |
    | 5n | time_fraction | t / episode_duration (t at the end of the step) | s / s |

    ## Rewards
    With the true error at the end of the step and τ the joint torque actually applied (after
    the actuator model; the controller's share included), per tick:

    - `reward_track` = −w_track Σ_i min((e_i/F_i)², 25)
    - `reward_torque` = −w_torque Σ_i mean_ticks(τ_i²) / torque_scale_i²   (`info["torque_rms"]` = √mean τ²)
    - `reward_rate` = −w_rate Σ_j (a_j − a_prev,j)²   (over the action's entries)
    - `reward_breach` = −w_breach on the step that ends the episode (breach, divergence or joint
      limit), else 0

    reward = ((reward_track + reward_torque) + reward_rate) + reward_breach exactly; the four terms
    are in `info`. Safe-RL channel: `info["cost"]` (1.0 on a step outside the funnel or ending in
    a breach, else 0.0), `info["constraint_values"]` = |e_i|/F_i − 1 per joint (≤ 0 inside the
    funnel, > 0 outside), `info["constraint_violation"]` (0/1). Also in `info`: `t`, `q`, `dq`,
    `e`, `bound` (true state at the end of the step), `agent_torque`, `gain_c`, `gain_k` (gains
    in force; zeros for a non-PCC controller) and `torque_rms`, each of n entries.

    ## Starting State
    q(0) = q_d(0) + `initial.error` of the config (or `reset(options={"initial_error": e})`, one
    value or n, rad), q̇(0) = `initial.velocity`. Each reset draws the episode's `sim.seed` (the
    sensor and disturbance noise) from `self.np_random`; with an exact sensor and no disturbance
    noise every episode is the same.

    Domain randomisation: with `randomize` (the schema of the tuner's `[scenarios]` table and of
    `ScorbotEnv`'s `randomize`: None, "default" or a dict of box fields, field → [lo, hi]) each
    reset draws u ~ U[0, 1]^d from `self.np_random`, one coordinate per dimension of the box for
    n joints (each per-joint field one dimension per joint; the noise seed is one), and the Rust
    box maps it (`Uncertainty::at_arm`, the law of the tuner's draws and of `falsify --arm`):
    factors on each link's friction, mass and inertia (the controller's nominal model is not
    told), the payload, the disturbance scale, the encoder, the sine reference per joint, the
    initial error (only when the box names `initial_error`; `reset(options=...)` overrides it).
    `info["episode_params"]` is the point drawn; `info["sim_seed"]` its noise seed.

    ## Episode End
    - Termination: the true error leaves the spec funnel (`info["breach"]` = {t, joint, error,
      bound, funnel}; funnel "controller" when a PCC met a measured state outside its own funnel),
      the state diverges (`info["divergence"]` = {t, joint, reason}: non-finite, or faster than
      `sim.max_velocity`), or a joint passes its position limit (`info["joint_limit"]` = {t,
      joint, q, limit}). A physically absurd episode (gains of 1e200, a huge torque) is legal and
      ends this way with finite outputs: the info holds the last finite state, and a reward term
      that overflowed is −1.8e308 (float max).
    - Truncation: `max_episode_steps` of the registration (500 steps = 5 s); the env itself also
      truncates when the simulated time reaches `episode_duration`.

    ## Arguments
    | parameter | type | default | description |
    |---|---|---|---|
    | mode | str | "residual" | "residual", "gains" or "torque" |
    | preset | str | "puma560-pcc" | arm preset (`funnelbot.arm_preset_names()`); None: `config` alone |
    | config | dict / path / None | None | `arm.toml` layer over the preset (a dict of its tables, or the file's path) |
    | overrides | list[str] | () | "key.path=value" overrides, as `simulate --set` (`"controller.k[2]=80"`) |
    | agent_period | float | 0.01 | agent period (s), a multiple of sim.sample_period; at most 10⁶ ticks per step |
    | episode_duration | float | 5.0 | simulated seconds per episode (replaces sim.duration); at most 10⁹ ticks |
    | torque_scale | float or (n,) | 2.0 (15.0 torque mode) | N·m per unit action, in (0, 1e6] |
    | c_bounds | (lo, hi), one (lo, hi) per joint, or None | None | gains mode: c ∈ [lo, hi] (0 < lo ≤ hi, hi/lo finite); None: [c_0/4, 4 c_0] |
    | k_bounds | (lo, hi), per joint, or None | None | gains mode: k ∈ [lo, hi]; None: [k_0/4, 4 k_0] |
    | w_track, w_torque, w_rate, w_breach | float | 1.0, 0.01, 0.01, 10.0 | reward weights (≥ 0) |
    | randomize | dict / "default" / None | None | uncertainty box of the episodes' deviations (tuner `[scenarios]` schema; see Starting State) |
    | render_mode | None | None | no rendering |
    | threads | int | 1 | rayon threads of the core, 1..=1024 |

    The defaults are those of `funnelbot.arm_env.ArmEnvSettings` (written once there); the
    instance keeps its settings as `env.settings`.

    ## Version History
    - v0: initial version.
    """

    metadata = {"render_modes": [], "render_fps": 100}

    def __init__(
        self,
        mode: str = _D.mode,
        preset: str | None = _D.preset,
        config: Mapping[str, Any] | str | Path | None = _D.config,
        overrides: Sequence[str] = _D.overrides,
        agent_period: float = _D.agent_period,
        episode_duration: float = _D.episode_duration,
        torque_scale: float | Sequence[float] | None = _D.torque_scale,
        c_bounds: Any = _D.c_bounds,
        k_bounds: Any = _D.k_bounds,
        w_track: float = _D.w_track,
        w_torque: float = _D.w_torque,
        w_rate: float = _D.w_rate,
        w_breach: float = _D.w_breach,
        randomize: Mapping[str, Any] | str | None = _D.randomize,
        render_mode: str | None = None,
        threads: int = _D.threads,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"invalid `render_mode` = {render_mode!r}: ArmEnv does not render (expected None)")
        #: The constructor's settings (defaults: `ArmEnvSettings`).
        self.settings = ArmEnvSettings.from_arguments(locals())
        self.mode = mode
        self.render_mode = None
        self._core = build_arm_core(1, self.settings)
        self.n_joints: int = self._core.n_joints
        #: The observation's entry names (5n + 1).
        self.obs_names: list[str] = self._core.obs_names()
        self.agent_period = float(agent_period)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.agent_period))}
        self.observation_space = spaces.Box(-OBS_LIMIT, OBS_LIMIT, (self._core.obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self._core.action_dim,), np.float32)
        self._obs = np.zeros((1, self._core.obs_dim), np.float32)
        self._all = np.ones(1, bool)
        self._box = None if randomize is None else parse_randomize(randomize, self.n_joints)

    @property
    def core(self) -> _core.ArmCore:
        """The Rust core (one sub-env)."""
        return self._core

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        initial_error = parse_arm_options(options)
        info = reset_arm_cores(self._core, self._all, [self.np_random], self._box, self._obs, initial_error)[0]
        return self._obs[0].copy(), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        a = check_actions(action, (self._core.action_dim,))
        return self._core.step_single(a)

    def close(self) -> None:
        pass
