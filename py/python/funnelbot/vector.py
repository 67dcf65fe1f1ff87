"""`ScorbotVecEnv`: a native `gymnasium.vector.VectorEnv`; one Rust call steps every sub-env in parallel."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from funnelbot import _core
from funnelbot._common import (
    DEFAULT_SETTINGS as _D,
    OBS_NAMES,
    EnvSettings,
    build_core,
    check_num_envs,
    check_threads,
    draw_episode,
    parse_options,
    parse_randomize,
)
from funnelbot._vector import NativeVecEnv
from funnelbot.env import action_space, observation_space


class ScorbotVecEnv(NativeVecEnv[_core.Core]):
    """`num_envs` independent `ScorbotEnv`s (same arguments, see its docstring) stepped by one
    call into Rust (rayon, `threads` threads; results do not depend on the thread count).

    Sub-env i reset with `seed=s` behaves exactly like `ScorbotEnv` reset with `seed=s + i`: each
    sub-env draws its episodes' deviations from the box `randomize` (None, "default" or a dict of
    the tuner's `[scenarios]` fields; see `ScorbotEnv`'s Starting State) with its own generator.
    `autoreset_mode`: NEXT_STEP (default; the step after a done resets that sub-env, returns reward
    0, terminated = truncated = False and ignores its action), SAME_STEP (`infos["final_obs"]`,
    `infos["final_info"]`) or DISABLED (reset with `options={"reset_mask": mask}`).
    `max_episode_steps` (passed by `gymnasium.make_vec`) truncates episodes like `TimeLimit`.
    Infos are dicts of arrays, each key `k` with its boolean mask `_k`.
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
        randomize: Mapping[str, Any] | str | None = _D.randomize,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        threads: int = _D.threads,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError("ScorbotVecEnv does not render; use ScorbotEnv(render_mode='rgb_array')")
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.num_envs = check_num_envs(num_envs)
        #: The constructor's settings (defaults: `funnelbot._common.EnvSettings`).
        self.settings = EnvSettings.from_arguments(locals())
        self._box = parse_randomize(randomize)
        self._core = build_core(self.num_envs, self.settings)
        self.mode = mode
        self._init_batch(observation_space(), action_space(self._core.action_dim), max_episode_steps)
        self.episode_params: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]

    @property
    def core(self) -> _core.Core:
        return self._core

    def set_threads(self, threads: int) -> None:
        """Change the number of rayon threads (results are identical for any count)."""
        self._core.set_threads(check_threads(threads))

    _parse_options = staticmethod(parse_options)

    def _reset_sub_envs(self, mask: np.ndarray, exact: Mapping[str, Any]) -> dict[str, Any]:
        idx = np.flatnonzero(mask)
        eps = [draw_episode(self._rngs[i], self._box, exact) for i in idx]
        self._core.reset(mask, eps, self._obs)
        infos: dict[str, Any] = {}
        for i, ep in zip(idx, eps):
            self.episode_params[i] = ep
            infos = self._add_info(infos, {"episode_params": dict(ep)}, int(i))
        return infos

    def _step_core(
        self, actions: Any, skip: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        # One call: validates the actions, steps the batch with the GIL released, returns fresh
        # reward/flag arrays and the vector info dict (masks: the sub-envs that stepped).
        return self._core.step(actions, skip, self._obs)
