"""`ArmVecEnv`: a native `gymnasium.vector.VectorEnv` of any serial arm; one Rust call steps every
sub-env in parallel."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from funnelbot import _core
from funnelbot._common import check_actions, check_count, check_num_envs, check_threads
from funnelbot.arm_env import (
    DEFAULT_ARM_SETTINGS as _D,
    OBS_LIMIT,
    ArmEnvSettings,
    build_arm_core,
    draw_seed,
    parse_arm_options,
)


class ArmVecEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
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
        self.settings = ArmEnvSettings(
            mode=mode,
            preset=preset,
            config=config,
            overrides=overrides,
            agent_period=agent_period,
            episode_duration=episode_duration,
            torque_scale=torque_scale,
            c_bounds=c_bounds,
            k_bounds=k_bounds,
            w_track=w_track,
            w_torque=w_torque,
            w_rate=w_rate,
            w_breach=w_breach,
            threads=threads,
        )
        self._core = build_arm_core(self.num_envs, self.settings)
        self.max_episode_steps = None if max_episode_steps is None else check_count("max_episode_steps", max_episode_steps)
        self.mode = mode
        self.n_joints: int = self._core.n_joints
        self.obs_names: list[str] = self._core.obs_names()
        d, m = self._core.obs_dim, self._core.action_dim
        self.single_observation_space = spaces.Box(-OBS_LIMIT, OBS_LIMIT, (d,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (m,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self._obs = np.zeros((n, d), np.float32)
        self._noskip = np.zeros(n, bool)
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n)]
        self._autoreset = np.zeros(n, bool)
        self._elapsed = np.zeros(n, np.int64)
        self._started = False

    @property
    def core(self) -> _core.ArmCore:
        return self._core

    def _reset_envs(self, mask: np.ndarray, initial_error: list[float] | None) -> dict[str, Any]:
        seeds = [draw_seed(self._rngs[i]) if mask[i] else 0 for i in range(self.num_envs)]
        self._core.reset(mask, seeds, self._obs, initial_error)
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            infos = self._add_info(infos, {"sim_seed": seeds[i]}, int(i))
        self._elapsed[mask] = 0
        self._autoreset[mask] = False
        return infos

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"invalid `seed`: {len(seeds)} seeds for num_envs = {n}")
        mask = np.ones(n, bool)
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,):
                raise ValueError(f"`options['reset_mask']` must be a bool numpy array of shape ({n},)")
            if not mask.any():
                raise ValueError("`options['reset_mask']` must contain at least one True value")
        initial_error = parse_arm_options(options)
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or not self._started:
                self._rngs[i] = seeding.np_random(seeds[i])[0]
        self._started = True
        infos = self._reset_envs(mask, initial_error)
        return self._obs.copy(), infos

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise ValueError("call reset() before step()")
        a = check_actions(actions, (self.num_envs, self._core.action_dim))
        skip = self._noskip
        reset_infos: dict[str, Any] | None = None
        if self._autoreset.any():
            if self.autoreset_mode == AutoresetMode.DISABLED:
                bad = np.flatnonzero(self._autoreset).tolist()
                raise ValueError(f"sub-envs {bad} are done: reset them with options={{'reset_mask': mask}} first")
            # NEXT_STEP: reset the sub-envs that ended on the last step; they skip this step.
            skip = self._autoreset.copy()
            reset_infos = self._reset_envs(skip, None)
        rewards, terminated, truncated, env_infos = self._core.step(a, skip, self._obs)
        infos: dict[str, Any] = {}
        for k, info in enumerate(env_infos):
            if info is not None:
                infos = self._add_info(infos, info, k)
        if reset_infos is None:
            self._elapsed += 1
        else:
            self._elapsed += ~skip
            infos.update(reset_infos)
        if self.max_episode_steps is not None:
            truncated |= ~terminated & (self._elapsed >= self.max_episode_steps)
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            if done.any():
                for i in np.flatnonzero(done):
                    final = {"final_obs": self._obs[i].copy(), "final_info": self._core.info(int(i))}
                    infos = self._add_info(infos, final, int(i))
                infos.update(self._reset_envs(done, None))
        else:
            self._autoreset = done
        return self._obs.copy(), rewards, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        pass
