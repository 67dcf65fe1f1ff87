"""`NativeVecEnv`: what the native vector envs (`ScorbotVecEnv`, `ArmVecEnv`) share, written once:
the seeds and reset mask of `reset`, the autoreset modes and `max_episode_steps` of `step`, and
the bookkeeping of both. Each subclass owns its core and says how to parse reset options, reset
sub-envs and step the core."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Generic, Protocol, TypeVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from funnelbot._common import check_actions, check_count


class BatchCore(Protocol):
    """What `NativeVecEnv` asks of a native core (`_core.Core`, `_core.ArmCore`)."""

    @property
    def action_dim(self) -> int: ...

    def info(self, i: int) -> dict[str, Any]: ...


CoreT = TypeVar("CoreT", bound=BatchCore)


class NativeVecEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray], Generic[CoreT]):
    """A vector env over one native core (a `CoreT`) of `num_envs` sub-envs, each with its own
    generator.

    Sub-env i reset with `seed=s` is seeded s + i (a list gives one seed per sub-env; a sub-env
    reset without a seed keeps its generator). `autoreset_mode`: NEXT_STEP (the step after a done
    resets that sub-env, which skips the step), SAME_STEP (`infos["final_obs"]`,
    `infos["final_info"]`) or DISABLED (reset with `options={"reset_mask": mask}`).
    """

    num_envs: int
    autoreset_mode: AutoresetMode
    max_episode_steps: int | None
    _core: CoreT
    #: The message of a seed list of the wrong length (`count`, `n`).
    _seed_count_error = "{count} seeds for num_envs = {n}"
    #: Check the actions in Python before every step (else only before an autoreset, and the core
    #: checks them).
    _check_actions_first = False

    def _init_batch(
        self, single_observation_space: spaces.Box, single_action_space: spaces.Box, max_episode_steps: int | None
    ) -> None:
        """The spaces, the buffers and the per-sub-env state; called once `num_envs` and the core
        are set."""
        self.max_episode_steps = None if max_episode_steps is None else check_count("max_episode_steps", max_episode_steps)
        self.single_observation_space = single_observation_space
        self.single_action_space = single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        assert single_observation_space.shape is not None
        self._obs = np.zeros((n, *single_observation_space.shape), np.float32)
        self._noskip = np.zeros(n, bool)  # read-only: the skip mask of a step without resets
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n)]
        self._autoreset = np.zeros(n, bool)
        self._elapsed = np.zeros(n, np.int64)
        self._started = False

    def _parse_options(self, options: dict[str, Any] | None) -> Any:
        """The episode options of `reset(options=...)` (the reset mask aside), checked."""
        raise NotImplementedError

    def _reset_sub_envs(self, mask: np.ndarray, exact: Any) -> dict[str, Any]:
        """Reset the sub-envs of `mask` with the parsed options `exact`, each drawing from its own
        generator; their reset infos."""
        raise NotImplementedError

    def _step_core(
        self, actions: Any, skip: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One step of the core (the sub-envs of `skip` stand still) into `self._obs`: rewards,
        terminated, truncated and the vector info dict."""
        raise NotImplementedError

    def _reset_envs(self, mask: np.ndarray, exact: Any) -> dict[str, Any]:
        infos = self._reset_sub_envs(mask, exact)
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
                raise ValueError(self._seed_count_error.format(count=len(seeds), n=n))
        mask = np.ones(n, bool)
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,):
                raise ValueError(f"`options['reset_mask']` must be a bool numpy array of shape ({n},)")
            if not mask.any():
                raise ValueError("`options['reset_mask']` must contain at least one True value")
        exact = self._parse_options(options)
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or not self._started:
                self._rngs[i] = seeding.np_random(seeds[i])[0]
        self._started = True
        infos = self._reset_envs(mask, exact)
        return self._obs.copy(), infos

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise ValueError("call reset() before step()")
        shape = (self.num_envs, self._core.action_dim)
        if self._check_actions_first:
            actions = check_actions(actions, shape)
        skip = self._noskip
        reset_infos: dict[str, Any] | None = None
        if self._autoreset.any():
            if self.autoreset_mode == AutoresetMode.DISABLED:
                bad = np.flatnonzero(self._autoreset).tolist()
                raise ValueError(f"sub-envs {bad} are done: reset them with options={{'reset_mask': mask}} first")
            # NEXT_STEP: reset the sub-envs that ended on the last step; they skip this step.
            # Bad actions must raise before that reset changes any state.
            if not self._check_actions_first:
                actions = check_actions(actions, shape)
            skip = self._autoreset.copy()
            reset_infos = self._reset_envs(skip, self._parse_options(None))
        rewards, terminated, truncated, infos = self._step_core(actions, skip)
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
                infos.update(self._reset_envs(done, self._parse_options(None)))
        else:
            self._autoreset = done
        return self._obs.copy(), rewards, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        pass
