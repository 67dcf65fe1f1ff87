"""`ScorbotEnv`: the Gymnasium env around the Rust stepping core (`funnelbot._core.Core`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from funnelbot import _core
from funnelbot._common import (
    DEFAULT_SETTINGS as _D,
    OBS_NAMES,
    EnvSettings,
    build_core,
    check_count,
    draw_episode,
    parse_options,
    parse_randomize,
)

OBS_LIMIT = float(_core.Core.obs_limit())


def observation_space() -> spaces.Box:
    return spaces.Box(-OBS_LIMIT, OBS_LIMIT, (len(OBS_NAMES),), np.float32)


def action_space(dim: int = 2) -> spaces.Box:
    return spaces.Box(-1.0, 1.0, (dim,), np.float32)


class ScorbotEnv(gym.Env[np.ndarray, np.ndarray]):
    r"""The 2-link Scorbot arm under a prescribed-performance funnel, stepped at the agent's period.

    ## Description
    A 2-link arm in the vertical plane (Han & Lee 2015) must track a reference q_d(t) while each
    joint's error e_i = q_i − q_d,i stays inside its funnel |e_i| < F_i(t) = (ρ0 − ρ∞)e^{−at} + ρ∞.
    The simulation is funnelbot's sampled 1 kHz loop (RK4 plant, DC motor with 12 V saturation in
    the default preset `paper-exp-sine-pcc`); the agent acts every `agent_period` (10 ms = 10
    controller ticks) and its action is held in between. Three modes (IDs):

    - `funnelbot/ScorbotResidual-v0` (`mode="residual"`): τ = u_PCC + a ⊙ torque_scale, a bounded
      residual torque added to the base PCC controller's command.
    - `funnelbot/ScorbotGains-v0` (`mode="gains"`): the agent schedules both PCC gains, c_i
      (inside r) and k_i (on r), on a log scale within their bounds:
      g = lo · (hi/lo)^{(a+1)/2}; the new gains act from the step's first tick (adaptive states
      kept). Gains held constant give, to the last bit, the episode of a config with those gains.
    - `funnelbot/ScorbotTorque-v0` (`mode="torque"`): the controller is open loop and the agent
      commands the joint torque τ = a ⊙ torque_scale directly.

    ## Action Space
    Clipped to [−1, 1]; NaN or a wrong shape raises `ValueError`.
    Residual/torque: `Box(-1, 1, (2,), float32)`, one entry per joint, N·m = a · torque_scale.
    Gains: `Box(-1, 1, (4,), float32)` = (a_c,1, a_c,2, a_k,1, a_k,2); a = −1 is the lower bound,
    +1 the upper, 0 the geometric mean.

    ## Observation Space
    `Box(-5, 5, (24,), float32)`; every entry is clipped to ±5. Signals are *measured*: the
    measurement the controller read at the step's last tick (through the configured sensor, e.g.
    encoder noise; taken at t − T_s, with the reference and funnel at that instant); the reset
    observation is the sensor's reading of the initial state at t = 0 (quantised and noisy like
    every later one, deterministic per seed), the reading the first tick's controller uses. F is
    the spec funnel on the side of the error.

    | index | name | meaning | unit before scaling |
    |---|---|---|---|
    | 0-1 | e_over_f | e_i / F_i(t) (|·| < 1 inside the funnel) | rad / rad |
    | 2-3 | de_scaled | 0.1 s · ė_i / F_i | (rad/s) / rad |
    | 4-5 | sin_q | sin q_i | — |
    | 6-7 | cos_q | cos q_i | — |
    | 8-9 | dq_scaled | q̇_i / 10 | rad/s |
    | 10-11 | qd_scaled | q_d,i / π | rad |
    | 12-13 | dqd_scaled | q̇_d,i / 10 | rad/s |
    | 14-15 | ddqd_scaled | q̈_d,i / 100 | rad/s² |
    | 16-17 | f_scaled | F_i(t) / ρ0_i | rad |
    | 18-19 | df_scaled | Ḟ_i(t) / (ρ0_i a_i) | rad/s |
    | 20-23 | prev_action | previous (clipped) action; 22-23 are 0 outside gains mode | — |

    ## Rewards
    With the true error at the end of the step and τ the joint torque actually applied (after
    the actuator model and its 12 V saturation; the base controller's share included), per tick:

    - `reward_track` = −w_track Σ_i min((e_i/F_i)², 25)            (funnel units)
    - `reward_torque` = −w_torque Σ_i mean_ticks(τ_i²) / torque_scale_i²   (`info["torque_rms"]` = √mean τ²)
    - `reward_rate` = −w_rate Σ_j (a_j − a_prev,j)²                 (over the action's entries)
    - `reward_breach` = −w_breach on the step that ends in a funnel breach or divergence, else 0

    reward = ((reward_track + reward_torque) + reward_rate) + reward_breach exactly; the four terms
    are in `info`. Safe-RL channel: `info["cost"]` (1.0 on a breach, else 0.0),
    `info["constraint_values"]` = |e_i|/F_i − 1 per joint (≤ 0 inside the funnel, > 0 outside),
    `info["constraint_violation"]` (0/1). `SafetyGymnasiumWrapper` returns the 6-tuple.

    ## Starting State
    q(0) = q_d(0) + initial error (config `initial.error`, or drawn), q̇(0) from the config. Each
    episode runs one *deviation* (the Rust `Deviation`) from the config: a point of the
    uncertainty box `randomize`, drawn at each reset from `self.np_random` as u ~ U[0, 1]^d (one
    coordinate per varying dimension of the box, the sim seed of the sensor and disturbance noise
    among them) mapped by the Rust box (`funnelbot._core.box_point`, the tuner's own law: scale
    factors and substeps log-uniform, everything else uniform); `reset(options=...)` then sets
    exact values for that episode; the deviation used is `info["episode_params"]`.

    `randomize` takes the schema of the tuner's `[scenarios]` table (`Uncertainty`): None (only
    the noise seed varies), "default" (the tuner's default box, `_core.default_box_json()`), or a
    dict of its fields; a field not given is not randomised (`randomize={"payload": [0, 0.3]}`
    randomises only the payload). Fields: [lo, hi] for `payload` (kg, added), `friction_scale`,
    `mass_scale`, `inertia_scale` (factors, drawn per joint), `disturbance_scale`, `encoder_noise`
    (rad), `reference_amplitude_scale`, `reference_frequency_scale` (factors per joint),
    `reference_offset` (rad per joint), `substeps` (integers); a number for `initial_error` (each
    joint's initial error uniform in [−e, e]; not given: the config's own), `encoder_resolution`
    (rad/count; 0 keeps the config's sensor; not given with `encoder_noise`: the default encoder,
    1.54e-4) and `velocity_cutoff_hz`. Bad values raise `ValueError` naming `randomize.<field>`.
    The box draws the reference factors per joint, as the tuner does; a circle or point-to-point
    reference takes one factor for both, so give those fields as [x, x] there.

    Options of `reset(options=...)`: exact values of the deviation (`funnelbot._core.episode_options()`,
    the fields of the Rust `Deviation`; factors
    multiply the config's, offsets add, the rest replace): `initial_error` (rad, per joint),
    `payload` (kg, added), `friction_scale`, `mass_scale`, `inertia_scale` (factors per joint),
    `disturbance_scale`, `reference_amplitude_scale`, `reference_frequency_scale` (factors),
    `reference_offset` (rad, added to a sine's offset), `encoder_noise` (rad; the sensor becomes
    the encoder `encoder_resolution` = 1.54e-4 rad, `velocity_cutoff_hz` = 200 Hz with this noise),
    `substeps` (RK4 substeps). Invalid values (e.g. an initial error outside the funnel) raise
    `ValueError` naming the field; an unknown option too, and a renamed one names its new name.

    ## Episode End
    - Termination: the true error leaves the spec funnel (`info["breach"]` = {t, joint, error,
      bound, funnel}), the PCC refuses a measured state outside its own funnel (funnel
      "controller"), or the state diverges (`info["divergence"]`: {t, joint, reason}). A
      physically absurd episode (a payload of 1e300 kg, a disturbance scaled by 1e12) is legal
      and ends this way; the info then holds the last finite state, and a reward term that
      overflowed is −1.8e308 (float max), so no output is ever NaN or infinite.
    - Truncation: `max_episode_steps` of the registration (500 steps = 5 s); the env itself also
      truncates when the simulated time reaches `episode_duration`.

    ## Arguments
    | parameter | type | default | description |
    |---|---|---|---|
    | mode | str | "residual" | "residual", "gains" or "torque" |
    | preset | str | "paper-exp-sine-pcc" | funnelbot preset (see `simulate --list-presets`) |
    | config | dict / path / None | None | config layer over the preset (same schema as TOML) |
    | overrides | list[str] | () | "key.path=value" overrides, as `simulate --set` |
    | agent_period | float | 0.01 | agent period (s), a multiple of sim.sample_period; at most 10⁶ ticks per step |
    | episode_duration | float | 5.0 | simulated seconds per episode; at most 10⁹ ticks (longer: split it, or raise sim.sample_period) |
    | torque_scale | float or (2,) | 2.0 (15.0 torque mode) | N·m per unit action, in (0, 1e6] |
    | c_bounds | (lo, hi), per joint ((lo, hi), (lo, hi)), or None | None | gains mode: c ∈ [lo, hi] (0 < lo ≤ hi, hi/lo finite); None: [c_0/4, 4 c_0] |
    | k_bounds | (lo, hi), per joint, or None | None | gains mode: k ∈ [lo, hi]; None: [k_0/4, 4 k_0] |
    | w_track, w_torque, w_rate, w_breach | float | 1.0, 0.01, 0.01, 10.0 | reward weights (≥ 0) |
    | randomize | dict / "default" / None | None | uncertainty box of the episodes' deviations (tuner `[scenarios]` schema; see Starting State): field → [lo, hi] or number; fields not given are not randomised |
    | render_mode | str | None | "rgb_array" |
    | threads | int | 1 | rayon threads of the core, 1..=1024 |

    The defaults are those of `funnelbot.EnvSettings` (written once there); the instance keeps the
    settings it was built with as `env.settings`.

    ## Version History
    - v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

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
        render_size: tuple[int, int] = (240, 360),
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"invalid `render_mode` = {render_mode!r}: expected None or 'rgb_array'")
        #: The constructor's settings (defaults: `funnelbot._common.EnvSettings`).
        self.settings = EnvSettings.from_arguments(locals())
        self.mode = mode
        self.render_mode = render_mode
        self._box = parse_randomize(randomize)
        self._core = build_core(1, self.settings)
        self.agent_period = float(agent_period)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.agent_period))}
        self.observation_space = observation_space()
        self.action_space = action_space(self._core.action_dim)
        self._obs = np.zeros((1, len(OBS_NAMES)), np.float32)
        self._all = np.ones(1, bool)
        if not (isinstance(render_size, (tuple, list)) and len(render_size) == 2):
            raise ValueError(f"invalid `render_size` = {render_size!r}: expected (width, height) in pixels")
        self._render_size = (check_count("render_size[0]", render_size[0]), check_count("render_size[1]", render_size[1]))
        self._last: dict[str, Any] | None = None
        self.episode_params: dict[str, Any] = {}

    @property
    def core(self) -> _core.Core:
        """The Rust core (one sub-env)."""
        return self._core

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        exact = parse_options(options)
        ep = draw_episode(self.np_random, self._box, exact)
        self._core.reset(self._all, [ep], self._obs)
        self.episode_params = ep
        self._last = None
        return self._obs[0].copy(), {"episode_params": dict(ep)}

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        # One call: the core validates the action (ValueError naming it), steps, and builds the
        # observation, the Python float/bools and the info dict.
        out = self._core.step_single(action)
        self._last = out[4]
        return out

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode != "rgb_array":
            return None
        from funnelbot.render import draw_frame

        if self._last is None:
            q = self._obs_angles()
            frame = draw_frame(self._render_size, self._core.link_lengths(), q, q, np.zeros(2), np.ones(2))
        else:
            info = self._last
            q = info["q"]
            frame = draw_frame(
                self._render_size, self._core.link_lengths(), q, q - info["e"], info["e"], info["bound"]
            )
        return frame

    def _obs_angles(self) -> np.ndarray:
        o = self._obs[0].astype(np.float64)
        return np.arctan2(o[4:6], o[6:8])

    def close(self) -> None:
        self._last = None


class SafetyGymnasiumWrapper(gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray]):
    """Returns Safety-Gymnasium's 6-tuple `(obs, reward, cost, terminated, truncated, info)`."""

    def step(self, action: Any) -> tuple[Any, ...]:  # type: ignore[override]
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, float(info.get("cost", 0.0)), terminated, truncated, info
