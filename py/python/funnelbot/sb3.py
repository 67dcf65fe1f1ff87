"""`ScorbotSB3VecEnv`: a native Stable-Baselines3 `VecEnv` over the Rust batch (no Python sub-envs).

SB3's vector API differs from Gymnasium's: `step` returns `(obs, rewards, dones, infos)` with
`infos` a list of dicts, a done sub-env is reset in the same step, its last observation is in
`infos[i]["terminal_observation"]` and `infos[i]["TimeLimit.truncated"]` says whether the episode
was cut by the time limit (True) or ended by a breach/divergence (False). Seeds come through
`seed(s)` (sub-env i gets `s + i`, as `ScorbotVecEnv.reset(seed=s)`), applied at the next reset.
Wrap with `stable_baselines3.common.vec_env.VecMonitor` for episode statistics.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvObs, VecEnvStepReturn

from funnelbot._common import MAX_EPISODE_STEPS
from funnelbot.vector import ScorbotVecEnv


class ScorbotSB3VecEnv(VecEnv):
    """`num_envs` Scorbot envs stepped by one call into Rust, with SB3's same-step reset.

    Keyword arguments are `ScorbotVecEnv`'s (the fields of `funnelbot._common.EnvSettings`:
    `mode`, `preset`, `config`, `randomize`, ...; see `ScorbotEnv`'s docstring) and take their
    defaults from there; `max_episode_steps` defaults to the registered 500 (5 s).
    """

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = MAX_EPISODE_STEPS, **kwargs: Any):
        if "autoreset_mode" in kwargs:
            raise ValueError("ScorbotSB3VecEnv always resets in the same step (SB3's convention)")
        self.venv = ScorbotVecEnv(
            num_envs=num_envs, max_episode_steps=max_episode_steps, autoreset_mode=AutoresetMode.DISABLED, **kwargs
        )
        super().__init__(int(num_envs), self.venv.single_observation_space, self.venv.single_action_space)
        self.mode = self.venv.mode
        self._actions: np.ndarray | None = None
        self._closed = False

    # --- core API -----------------------------------------------------------------------------

    def reset(self) -> VecEnvObs:
        seeds = self._seeds
        if all(s is None for s in seeds):
            obs, _ = self.venv.reset()
        else:
            obs, _ = self.venv.reset(seed=list(seeds))
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise ValueError("step_async() must be called before step_wait()")
        actions, self._actions = self._actions, None
        # Gymnasium-style step; sub-envs that end here are reset below, in the same step.
        obs, rewards, terminated, truncated, _ = self.venv.step(actions)
        core = self.venv.core
        infos: list[dict[str, Any]] = [core.info(i) for i in range(self.num_envs)]
        dones = terminated | truncated
        if dones.any():
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            obs, _ = self.venv.reset(options={"reset_mask": dones})
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self._closed = True

    # --- attribute and method access ----------------------------------------------------------

    def _indices_of(self, indices: None | int | Iterable[int]) -> list[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: None | int | Iterable[int] = None) -> list[Any]:
        """Attributes shared by all sub-envs (one Rust core): the same value for every index."""
        if attr_name == "render_mode":
            value: Any = None
        elif attr_name in ("observation_space", "action_space"):
            value = getattr(self, attr_name)
        else:
            value = getattr(self.venv, attr_name)
        return [value for _ in self._indices_of(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: None | int | Iterable[int] = None) -> None:
        """Sets the attribute on the shared vector env (it applies to every sub-env)."""
        self._indices_of(indices)
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: None | int | Iterable[int] = None, **method_kwargs: Any
    ) -> list[Any]:
        """Calls a method of the shared vector env once and returns its result for each index."""
        idx = self._indices_of(indices)
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type, indices: None | int | Iterable[int] = None) -> list[bool]:
        return [False for _ in self._indices_of(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]
