"""The native vector env: make_vec modes, seeding, thread-count independence, autoreset semantics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import funnelbot
from conftest import rollout

N = 4


@pytest.mark.parametrize("mode", ["vector_entry_point", "sync", "async"])
def test_make_vec_modes(env_id: str, mode: str) -> None:
    envs = gym.make_vec(env_id, num_envs=3, vectorization_mode=mode)
    obs, infos = envs.reset(seed=0)
    assert obs.shape == (3, 24) and obs.dtype == np.float32
    for _ in range(3):
        obs, r, te, tr, infos = envs.step(envs.action_space.sample())
        assert obs.shape == (3, 24) and r.shape == (3,) and te.dtype == np.bool_ and tr.dtype == np.bool_
        assert envs.observation_space.contains(obs)
    assert infos["constraint_values"].shape == (3, 2) and infos["_cost"].all()
    envs.close()


def test_vector_entry_point_gets_time_limit_and_autoreset_metadata() -> None:
    envs = gym.make_vec("funnelbot/ScorbotResidual-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert envs.unwrapped.max_episode_steps == 500
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP


def test_vector_equals_single_envs_seeded_seed_plus_i(env_id: str) -> None:
    mode = funnelbot.ENV_IDS[env_id]
    kw = {"randomize": {"payload": [0.0, 0.3], "initial_error": 0.05}}
    venv = funnelbot.ScorbotVecEnv(num_envs=N, mode=mode, **kw)
    dim = venv.single_action_space.shape[0]
    actions = np.random.default_rng(1).uniform(-1, 1, (15, N, dim)).astype(np.float32)
    vobs, _ = venv.reset(seed=10)
    steps = [venv.step(a) for a in actions]
    for i in range(N):
        obs, rew, te, tr = rollout(funnelbot.ScorbotEnv(mode=mode, **kw), 10 + i, actions[:, i])
        k = len(rew)
        np.testing.assert_array_equal(vobs[i], obs[0])
        np.testing.assert_array_equal(np.array([s[0][i] for s in steps[:k]]), obs[1:])
        np.testing.assert_array_equal(np.array([s[1][i] for s in steps[:k]]), rew)


@pytest.mark.parametrize("autoreset", list(AutoresetMode))
def test_vector_deterministic_across_thread_counts(autoreset: AutoresetMode) -> None:
    actions = np.random.default_rng(2).uniform(-1, 1, (40, N, 2)).astype(np.float32)

    def run(threads: int):
        venv = funnelbot.ScorbotVecEnv(
            num_envs=N, mode="torque", threads=threads, max_episode_steps=7, autoreset_mode=autoreset,
            randomize={"friction_scale": [0.5, 1.5], "encoder_noise": [0.0, 1e-4]},
        )
        out = [venv.reset(seed=3)[0]]
        for a in actions:
            obs, r, te, tr, _ = venv.step(a)
            out += [obs, r, te, tr]
            if autoreset == AutoresetMode.DISABLED and (te | tr).any():
                out.append(venv.reset(options={"reset_mask": te | tr})[0])
        return out

    a, b = run(1), run(2)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    venv = funnelbot.ScorbotVecEnv(num_envs=N)
    venv.set_threads(2)
    assert venv.core.threads == 2


def _short(autoreset: AutoresetMode) -> funnelbot.ScorbotVecEnv:
    # Env 0 truncates after 3 steps; env 1 breaches (full torque) a few steps later.
    return funnelbot.ScorbotVecEnv(num_envs=2, mode="torque", max_episode_steps=3, autoreset_mode=autoreset)


def test_next_step_autoreset() -> None:
    venv = funnelbot.ScorbotVecEnv(
        num_envs=2, mode="torque", max_episode_steps=3, randomize={"initial_error": 0.1}
    )
    venv.reset(seed=0)
    ref = funnelbot.ScorbotVecEnv(num_envs=2, mode="torque", randomize={"initial_error": 0.1})
    ref.reset(seed=0)
    a = np.zeros((2, 2), np.float32)
    for _ in range(2):
        _, r, te, tr, _ = venv.step(a)
        assert not (te | tr).any()
    obs, r, te, tr, infos = venv.step(a)
    assert tr.all() and not te.any()
    # The step after a done resets: reward 0, not done, the action is ignored, the obs is a reset obs.
    obs, r, te, tr, infos = venv.step(np.ones((2, 2), np.float32))
    np.testing.assert_array_equal(r, [0.0, 0.0])
    assert not (te | tr).any()
    assert not infos["_cost"].any() and infos["_episode_params"].all()
    # Reset obs: the next episode of each sub-env's generator, as a reset without a seed gives.
    second, _ = ref.reset()
    np.testing.assert_array_equal(obs, second)
    obs2, r2, *_ = venv.step(a)
    assert (r2 != 0).all()


def test_next_step_autoreset_on_termination() -> None:
    venv = funnelbot.ScorbotVecEnv(num_envs=2, mode="torque")
    venv.reset(seed=0)
    a = np.array([[1.0, -1.0], [0.0, 0.0]], np.float32)
    for _ in range(300):
        _, r, te, tr, infos = venv.step(a)
        if te[0]:
            break
    assert te[0] and infos["_breach"][0] and infos["breach"]["funnel"][0] == "spec"
    _, r, te, tr, infos = venv.step(a)
    assert r[0] == 0.0 and not te[0] and not tr[0]
    assert infos["_episode_params"][0] and not infos["_episode_params"][1]
    assert not infos["_cost"][0] and infos["_cost"][1]


def test_same_step_autoreset() -> None:
    venv = _short(AutoresetMode.SAME_STEP)
    venv.reset(seed=0)
    a = np.zeros((2, 2), np.float32)
    venv.step(a)
    venv.step(a)
    obs, r, te, tr, infos = venv.step(a)
    assert tr.all()
    assert infos["_final_obs"].all() and infos["final_obs"][0].shape == (24,)
    assert infos["final_info"]["_t"].all()
    np.testing.assert_allclose(infos["final_info"]["t"], [0.03, 0.03])
    # The returned obs are the reset obs (t = 0: F/ρ0 = 1), not the final obs.
    np.testing.assert_array_equal(obs[:, 16:18], np.ones((2, 2), np.float32))
    assert not np.array_equal(obs[0], infos["final_obs"][0])
    obs, r, te, tr, infos = venv.step(a)
    assert (r != 0).all() and not (te | tr).any()


def test_disabled_autoreset_with_reset_mask() -> None:
    venv = _short(AutoresetMode.DISABLED)
    venv.reset(seed=0)
    a = np.zeros((2, 2), np.float32)
    for _ in range(3):
        obs, r, te, tr, _ = venv.step(a)
    assert tr.all()
    with pytest.raises(ValueError, match="reset_mask"):
        venv.step(a)
    mask = np.array([True, False])
    with pytest.raises(ValueError):
        venv.reset(options={"reset_mask": np.array([False, False])})
    obs, infos = venv.reset(options={"reset_mask": mask})
    assert infos["_episode_params"].tolist() == [True, False]
    with pytest.raises(ValueError):
        venv.step(a)  # sub-env 1 is still done
    venv.reset(options={"reset_mask": np.array([False, True])})
    obs, r, te, tr, _ = venv.step(a)
    assert not (te | tr).any()


def test_vector_bad_actions() -> None:
    venv = funnelbot.ScorbotVecEnv(num_envs=2)
    venv.reset(seed=0)
    for bad in (np.zeros((2, 3)), np.zeros(2), np.array([[0.0, np.nan], [0.0, 0.0]])):
        with pytest.raises(ValueError):
            venv.step(bad)
    venv.step(np.zeros((2, 2)))


def test_seed_list() -> None:
    a = funnelbot.ScorbotVecEnv(num_envs=2, randomize={"payload": [0, 1]})
    b = funnelbot.ScorbotVecEnv(num_envs=2, randomize={"payload": [0, 1]})
    oa, _ = a.reset(seed=[5, 6])
    ob, _ = b.reset(seed=5)
    np.testing.assert_array_equal(oa, ob)
    assert a.episode_params == b.episode_params
    with pytest.raises(ValueError):
        a.reset(seed=[1, 2, 3])
