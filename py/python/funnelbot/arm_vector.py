"""`ArmVecEnv`: a native `gymnasium.vector.VectorEnv` of any serial arm; one Rust call steps every
sub-env in parallel."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from funnelbot import _core
from funnelbot._common import check_num_envs
from funnelbot._vector import NativeVecEnv
from funnelbot.arm_env import (
    DEFAULT_ARM_SETTINGS as _D,
    OBS_LIMIT,
    ArmEnvSettings,
    build_arm_core,
    parse_arm_options,
    reset_arm_cores,
)
from funnelbot._common import parse_randomize


class ArmVecEnv(NativeVecEnv[_core.ArmCore]):
    """`num_envs` independent `ArmEnv`s (same arguments, see its docstring) stepped by one call
    into Rust (rayon, `threads` threads; results do not depend on the thread count).

    Sub-env i reset with `seed=s` behaves exactly like `ArmEnv` reset with `seed=s + i` (a list
    gives one seed per sub-env). `autoreset_mode`: NEXT_STEP (default; the step after a done
    resets that sub-env, returns reward 0, terminated = truncated = False and ignores its action),
    SAME_STEP (`infos["final_obs"]`, `infos["final_info"]`) or DISABLED (reset with
    `options={"reset_mask": mask}`). `max_episode_steps` (passed by `gymnasium.make_vec`)
    truncates episodes like `TimeLimit`. Infos are dicts of arrays, each key `k` with its boolean
    mask `_k`.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}
    _seed_count_error = "invalid `seed`: {count} seeds for num_envs = {n}"
    _check_actions_first = True

    def __init__(
        self,
        num_envs: int = 1,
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
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        threads: int = _D.threads,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"invalid `render_mode` = {render_mode!r}: ArmVecEnv does not render (expected None)")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"invalid `autoreset_mode` = {autoreset_mode!r}: expected NextStep, SameStep or Disabled"
            ) from None
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.num_envs = check_num_envs(num_envs)
        #: The constructor's settings (defaults: `ArmEnvSettings`).
        self.settings = ArmEnvSettings.from_arguments(locals())
        self._core = build_arm_core(self.num_envs, self.settings)
        self.mode = mode
        self.n_joints: int = self._core.n_joints
        self.obs_names: list[str] = self._core.obs_names()
        self._box = None if randomize is None else parse_randomize(randomize, self.n_joints)
        self._init_batch(
            spaces.Box(-OBS_LIMIT, OBS_LIMIT, (self._core.obs_dim,), np.float32),
            spaces.Box(-1.0, 1.0, (self._core.action_dim,), np.float32),
            max_episode_steps,
        )

    @property
    def core(self) -> _core.ArmCore:
        return self._core

    _parse_options = staticmethod(parse_arm_options)

    def _reset_sub_envs(self, mask: np.ndarray, initial_error: list[float] | None) -> dict[str, Any]:
        per_env = reset_arm_cores(self._core, mask, self._rngs, self._box, self._obs, initial_error)
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            infos = self._add_info(infos, per_env[i], int(i))
        return infos

    def _step_core(
        self, actions: Any, skip: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        rewards, terminated, truncated, env_infos = self._core.step(actions, skip, self._obs)
        infos: dict[str, Any] = {}
        for k, info in enumerate(env_infos):
            if info is not None:
                infos = self._add_info(infos, info, k)
        return rewards, terminated, truncated, infos
