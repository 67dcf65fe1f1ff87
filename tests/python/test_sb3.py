"""Stable-Baselines3: the checker on every ID, the native VecEnv adapter step by step, and smoke
training runs (PPO, SAC) of the training script's code path so it cannot rot."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv, VecMonitor  # noqa: E402

import funnelbot  # noqa: E402
from funnelbot.sb3 import ScorbotSB3VecEnv  # noqa: E402


def test_sb3_check_env(env_id: str) -> None:
    env = gym.make(env_id)
    check_env(env, warn=True)
    env.close()


def test_adapter_is_a_native_vec_env(env_id: str) -> None:
    mode = funnelbot.ENV_IDS[env_id]
    venv = ScorbotSB3VecEnv(num_envs=3, mode=mode)
    assert isinstance(venv, VecEnv) and venv.num_envs == 3
    assert venv.observation_space.shape == (24,)
    assert venv.action_space.shape == ((4,) if mode == "gains" else (2,))
    venv.seed(5)
    obs = venv.reset()
    assert obs.shape == (3, 24) and obs.dtype == np.float32
    obs, rewards, dones, infos = venv.step(np.zeros((3,) + venv.action_space.shape, np.float32))
    assert obs.shape == (3, 24) and rewards.shape == (3,) and dones.dtype == np.bool_
    assert isinstance(infos, list) and len(infos) == 3 and all(isinstance(i, dict) for i in infos)
    assert all("reward_track" in i and "cost" in i for i in infos)
    venv.close()
    venv.close()


def test_adapter_equals_single_envs_seeded_seed_plus_i() -> None:
    venv = ScorbotSB3VecEnv(num_envs=2, mode="residual", randomize={"initial_error": 0.05})
    venv.seed(10)
    vobs = venv.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (12, 2, 2)).astype(np.float32)
    steps = [venv.step(a) for a in actions]
    for i in range(2):
        env = funnelbot.ScorbotEnv(mode="residual", randomize={"initial_error": 0.05})
        obs, _ = env.reset(seed=10 + i)
        np.testing.assert_array_equal(vobs[i], obs)
        for a, (o, r, d, _) in zip(actions[:, i], steps):
            obs, rew, *_ = env.step(a)
            np.testing.assert_array_equal(o[i], obs)
            assert r[i] == np.float32(rew) and not d[i]


def test_same_step_reset_on_time_limit() -> None:
    venv = ScorbotSB3VecEnv(num_envs=2, mode="torque", max_episode_steps=3)
    venv.seed(0)
    first = venv.reset()
    a = np.zeros((2, 2), np.float32)
    for _ in range(2):
        _, _, dones, infos = venv.step(a)
        assert not dones.any() and "terminal_observation" not in infos[0]
    obs, rewards, dones, infos = venv.step(a)
    assert dones.all() and (rewards != 0).all()
    for i in range(2):
        assert infos[i]["TimeLimit.truncated"] is True
        term = infos[i]["terminal_observation"]
        assert term.shape == (24,) and not np.array_equal(term, obs[i])
        np.testing.assert_allclose(infos[i]["t"], 0.03)
    # The returned obs are reset obs: t = 0, F/ρ0 = 1, and the sub-env steps on at once.
    np.testing.assert_array_equal(obs[:, 16:18], np.ones((2, 2), np.float32))
    np.testing.assert_array_equal(obs, first)  # no randomisation: the same initial state
    _, rewards, dones, _ = venv.step(a)
    assert not dones.any() and (rewards != 0).all()


def test_same_step_reset_on_breach_is_not_truncated() -> None:
    venv = ScorbotSB3VecEnv(num_envs=2, mode="torque", torque_scale=15.0)
    venv.seed(0)
    venv.reset()
    a = np.array([[1.0, 1.0], [0.0, 0.0]], np.float32)
    for _ in range(500):
        _, rewards, dones, infos = venv.step(a)
        if dones[0]:
            break
    assert dones[0] and infos[0]["TimeLimit.truncated"] is False and "breach" in infos[0]
    assert infos[0]["cost"] == 1.0 and rewards[0] < -5.0


def test_under_vec_monitor_episode_statistics() -> None:
    venv = VecMonitor(ScorbotSB3VecEnv(num_envs=2, mode="residual", max_episode_steps=4))
    venv.seed(1)
    venv.reset()
    total = np.zeros(2)
    for _ in range(4):
        _, rewards, dones, infos = venv.step(np.zeros((2, 2), np.float32))
        total += rewards
    assert dones.all()
    for i in range(2):
        ep = infos[i]["episode"]
        assert ep["l"] == 4 and ep["r"] == pytest.approx(total[i], rel=1e-5)


def test_attr_and_method_access() -> None:
    venv = ScorbotSB3VecEnv(num_envs=3, mode="gains")
    assert venv.get_attr("mode") == ["gains"] * 3
    assert venv.get_attr("render_mode", indices=[0, 2]) == [None, None]
    assert venv.get_attr("action_space")[0].shape == (4,)
    venv.set_attr("episode_label", "x")
    assert venv.get_attr("episode_label", indices=1) == ["x"]
    assert venv.env_method("set_threads", 2, indices=[0, 1]) == [None, None]
    assert venv.venv.core.threads == 2
    assert venv.env_is_wrapped(gym.Wrapper) == [False] * 3
    with pytest.raises(ValueError, match="same step"):
        ScorbotSB3VecEnv(num_envs=1, autoreset_mode="NextStep")


def test_seed_gives_reproducible_resets() -> None:
    a, b = ScorbotSB3VecEnv(num_envs=2, randomize={"payload": [0, 1]}), ScorbotSB3VecEnv(num_envs=2, randomize={"payload": [0, 1]})
    a.seed(3)
    b.seed(3)
    np.testing.assert_array_equal(a.reset(), b.reset())
    assert a.venv.episode_params == b.venv.episode_params


def _train(tmp_path, algo: str, steps: int, n_envs: int, mode: str = "residual", extra: tuple[str, ...] = ()) -> str:
    from experiments_train import train  # type: ignore[import-not-found]

    out = tmp_path / algo
    train.main(["--algo", algo, "--mode", mode, "--steps", str(steps), "--seed", "0",
                "--n-envs", str(n_envs), "--out", str(out), "--eval-seeds", "2", "--episode-steps", "50",
                "--no-progress", *extra])
    assert (out / "model.zip").is_file() and (out / "learning_curve.png").is_file()
    table = (out / "eval.md").read_text()
    assert "trained" in table and "base controller" in table
    return table


def test_smoke_train_ppo(tmp_path, train_module) -> None:
    _train(tmp_path, "ppo", 2048, 4)


def test_smoke_train_sac(tmp_path, train_module) -> None:
    _train(tmp_path, "sac", 500, 1)


def test_smoke_train_gains_on_a_base_config(tmp_path, train_module) -> None:
    from pathlib import Path

    tuned = Path(__file__).resolve().parents[2] / "experiments" / "scripts" / "train" / "tuned-pcc.toml"
    table = _train(tmp_path, "ppo", 512, 2, mode="gains",
                   extra=("--base-config", str(tuned), "--w-breach", "100", "--compare-action", "1", "1", "1", "1"))
    assert "constant action [1.0, 1.0, 1.0, 1.0]" in table and "tuned-pcc.toml" in table
