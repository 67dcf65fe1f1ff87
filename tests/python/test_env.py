"""The single env: the standard checkers, determinism, rewards, termination, render, bad input."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import funnelbot
from conftest import WIDE, rollout


def test_ids_are_registered_with_time_limit(env_id: str) -> None:
    spec = gym.spec(env_id)
    assert spec.max_episode_steps == 500
    assert spec.vector_entry_point == "funnelbot.vector:ScorbotVecEnv"


def test_gymnasium_check_env(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()
    env.close()  # twice is fine


def test_step_types_and_spaces(env_id: str) -> None:
    env = gym.make(env_id)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    obs, r, te, tr, info = env.step(env.action_space.sample())
    assert type(r) is float and type(te) is bool and type(tr) is bool
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info["constraint_values"].shape == (2,)
    assert info["cost"] in (0.0, 1.0) and info["constraint_violation"] in (0, 1)


def test_same_seed_same_trajectory(env_id: str) -> None:
    actions = np.random.default_rng(3).uniform(-1, 1, (40, 4)).astype(np.float32)
    kw = {"randomize": {"payload": [0.0, 0.3], "friction_scale": [0.8, 1.2], "encoder_noise": [0.0, 1e-4]}}
    a = rollout(gym.make(env_id, **kw), 7, actions)
    b = rollout(gym.make(env_id, **kw), 7, actions)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = rollout(gym.make(env_id, **kw), 8, actions)
    assert not np.array_equal(a[0], c[0]) or not np.array_equal(a[1], c[1])


def test_reward_terms_sum_exactly(env_id: str) -> None:
    env = gym.make(env_id, w_torque=0.3, w_rate=0.2, w_track=1.5)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        _, r, te, tr, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        terms = [info[k] for k in ("reward_track", "reward_torque", "reward_rate", "reward_breach")]
        assert r == ((terms[0] + terms[1]) + terms[2]) + terms[3]
        assert r == sum(terms)
        if te or tr:
            break


def test_breach_terminates_with_record() -> None:
    env = gym.make("funnelbot/ScorbotTorque-v0")
    env.reset(seed=0)
    for step in range(200):
        _, r, te, tr, info = env.step(np.array([1.0, -1.0], np.float32))
        if te:
            break
    assert te and not tr, "full torque must leave the funnel"
    b = info["breach"]
    assert b["funnel"] == "spec" and b["joint"] in (1, 2) and abs(b["error"]) >= b["bound"]
    assert info["cost"] == 1.0 and info["constraint_violation"] == 1
    assert info["reward_breach"] == -10.0
    assert np.max(info["constraint_values"]) >= 0.0
    with pytest.raises(ValueError, match="reset"):
        env.step(np.zeros(2, np.float32))


def test_time_limit_truncates() -> None:
    env = gym.make("funnelbot/ScorbotResidual-v0", max_episode_steps=5)
    env.reset(seed=0)
    for i in range(5):
        _, _, te, tr, _ = env.step(np.zeros(2, np.float32))
    assert tr and not te


def test_env_truncates_at_episode_duration() -> None:
    env = funnelbot.ScorbotEnv(episode_duration=0.05)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_render_rgb_array(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame0 = env.render()
    env.step(env.action_space.sample())
    frame = env.render()
    for f in (frame0, frame):
        assert f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3 and f.shape[:2] == (240, 360)
    assert frame.std() > 0


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [0.0], [[0.0, 0.0]], [0.0, 0.0, 0.0], "x"])
def test_bad_actions_raise_value_error(bad) -> None:
    env = gym.make("funnelbot/ScorbotResidual-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.unwrapped.step(bad)
    env.unwrapped.step(np.zeros(2))  # still usable


def test_out_of_range_actions_are_clipped() -> None:
    a = funnelbot.ScorbotEnv(mode="torque")
    b = funnelbot.ScorbotEnv(mode="torque")
    a.reset(seed=0)
    b.reset(seed=0)
    oa = a.step(np.array([5.0, -7.0]))[0]
    ob = b.step(np.array([1.0, -1.0]))[0]
    np.testing.assert_array_equal(oa, ob)


def _pcc_gains(env) -> tuple[list[float], list[float]]:
    import tomllib

    ctrl = tomllib.loads(env.unwrapped.core.config_toml())["controller"]
    return list(ctrl["c"]), list(ctrl["k"])


@pytest.mark.parametrize("action", [[0.3, -0.7, 0.55, -0.2], [-1.0, 1.0, 1.0, -1.0]])
def test_constant_scheduled_gains_equal_a_config_with_those_gains_bit_for_bit(action) -> None:
    """Gains held constant by the agent give the same episode, to the last bit, as the base
    controller configured with those gains (residual env, zero residual)."""
    g = funnelbot.ScorbotEnv(mode="gains")
    g.reset(seed=4)
    first = g.step(np.array(action, np.float32))
    c, k = first[4]["gain_c"].tolist(), first[4]["gain_k"].tolist()
    r = funnelbot.ScorbotEnv(
        mode="residual", overrides=[f"controller.c=[{c[0]!r}, {c[1]!r}]", f"controller.k=[{k[0]!r}, {k[1]!r}]"]
    )
    r.reset(seed=4)
    rc, rk = _pcc_gains(r)
    assert rc == [float(x) for x in c] and rk == [float(x) for x in k]
    steps = [first] + [g.step(np.array(action, np.float32)) for _ in range(59)]
    for og, _, teg, trg, ig in steps:
        orr, _, ter, trr, ir = r.step(np.zeros(2))
        np.testing.assert_array_equal(og[:20], orr[:20])
        for key in ("q", "dq", "e", "torque_rms"):
            np.testing.assert_array_equal(ig[key], ir[key])
        assert ig["reward_track"] == ir["reward_track"] and ig["reward_torque"] == ir["reward_torque"]
        assert (teg, trg) == (ter, trr)
        np.testing.assert_array_equal(ig["gain_c"], c)
        np.testing.assert_array_equal(ig["gain_k"], k)


def test_gains_mode_schedules_c_and_k_on_a_log_scale() -> None:
    g = funnelbot.ScorbotEnv(mode="gains")
    assert g.action_space.shape == (4,)
    c0, k0 = _pcc_gains(g)
    g.reset(seed=0)
    info = g.step(np.array([1.0, -1.0, -1.0, 1.0]))[4]
    np.testing.assert_allclose(info["gain_c"], [4 * c0[0], c0[1] / 4], rtol=1e-12)
    np.testing.assert_allclose(info["gain_k"], [k0[0] / 4, 4 * k0[1]], rtol=1e-12)
    info = g.step(np.zeros(4))[4]
    np.testing.assert_allclose(info["gain_c"], c0, rtol=1e-12)
    np.testing.assert_allclose(info["gain_k"], k0, rtol=1e-12)
    np.testing.assert_array_equal(info["agent_torque"], [0.0, 0.0])


def test_gains_mode_bounds_are_constructor_args() -> None:
    g = funnelbot.ScorbotEnv(mode="gains", c_bounds=(1.0, 9.0), k_bounds=((2.0, 2.0), (3.0, 12.0)))
    g.reset(seed=0)
    info = g.step(np.array([-1.0, 0.0, 0.5, 0.0]))[4]
    np.testing.assert_allclose(info["gain_c"], [1.0, 3.0], rtol=1e-12)
    np.testing.assert_array_equal(info["gain_k"][0], 2.0)
    np.testing.assert_allclose(info["gain_k"][1], 6.0, rtol=1e-12)
    for bad in [(0.0, 1.0), (2.0, 1.0), (1.0, math.inf), (1.0, 2.0, 3.0)]:
        with pytest.raises(ValueError, match="c_bounds"):
            funnelbot.ScorbotEnv(mode="gains", c_bounds=bad)


def test_torque_reward_uses_the_applied_joint_torque() -> None:
    """reward_torque = −w_torque Σ mean(τ²)/torque_scale², τ the applied torque (also for a zero residual)."""
    env = funnelbot.ScorbotEnv(mode="residual", w_torque=0.5, torque_scale=(2.0, 4.0))
    env.reset(seed=1)
    info = env.step(np.zeros(2))[4]
    rms = info["torque_rms"]
    assert np.all(rms > 0.0)
    expected = -0.5 * (rms[0] ** 2 / 4.0 + rms[1] ** 2 / 16.0)
    assert info["reward_torque"] == pytest.approx(expected, rel=1e-12)


def test_torque_mode_matches_simulate_open_loop_bit_for_bit() -> None:
    """The env's physics is the core's: ScorbotTorque-v0 with a fixed torque sequence equals
    `funnelbot.simulate` with the `open_loop` controller and the same table, to the last bit."""
    env = funnelbot.ScorbotEnv(mode="torque", overrides=WIDE, torque_scale=(6.0, 3.0))
    env.reset(seed=11)
    actions = np.random.default_rng(5).uniform(-1, 1, (60, 2)).astype(np.float32)
    qs, dqs = [], []
    for a in actions:
        _, _, te, tr, info = env.step(a)
        assert not te and not tr
        qs.append(info["q"])
        dqs.append(info["dq"])
    ticks = env.core.ticks_per_step
    dt = env.core.sample_period
    tau = actions.astype(np.float64) * np.array([6.0, 3.0])
    table = np.column_stack([np.array([float(j * ticks) * dt for j in range(len(actions))]), tau])
    res = funnelbot.simulate(
        preset="paper-exp-sine-pcc",
        config={"controller": {"kind": "open_loop"}},
        overrides=[
            *WIDE,
            f"sim.seed={env.unwrapped.episode_params['seed']}",
            "sim.stop_on_breach=true",
            f"sim.duration={len(actions) * ticks * dt}",
            f"sim.log_period={ticks * dt}",
        ],
        torque_table=table,
    )
    assert res.metrics["completed"]
    tr = res.trajectory
    assert tr is not None
    np.testing.assert_array_equal(tr["q"][1 : len(qs) + 1], np.array(qs))
    np.testing.assert_array_equal(tr["dq"][1 : len(qs) + 1], np.array(dqs))
    np.testing.assert_array_equal(tr["tau_cmd"][: len(qs)], tau)


def test_reset_options_set_exact_values() -> None:
    env = funnelbot.ScorbotEnv()
    obs, info = env.reset(seed=0, options={"initial_error": [0.1, -0.02]})
    assert info["episode_params"]["initial_error"] == [0.1, -0.02]
    np.testing.assert_allclose(obs[:2], [0.1 / 0.2, -0.02 / 0.2], rtol=1e-6)


def test_safety_wrapper_six_tuple() -> None:
    env = funnelbot.SafetyGymnasiumWrapper(gym.make("funnelbot/ScorbotTorque-v0"))
    env.reset(seed=0)
    out = env.step(np.ones(2, np.float32))
    assert len(out) == 6 and out[2] == out[5]["cost"]


def test_reset_observation_goes_through_the_encoder() -> None:
    """The first observation is the encoder's reading of the initial state, not the exact state:
    sin/cos of the quantised angle, and e/F from it (a coarse 0.01 rad encoder makes it visible)."""
    res = 0.01
    encoder = {"sensor": {"kind": "encoder", "resolution": res, "velocity_cutoff_hz": 50.0}}
    options = {"initial_error": [-0.0537, 0.0421]}
    exact_env = funnelbot.ScorbotEnv()
    exact, _ = exact_env.reset(seed=0, options=options)
    enc_env = funnelbot.ScorbotEnv(config=encoder)
    obs, _ = enc_env.reset(seed=0, options=options)
    q = np.arctan2(exact[4:6].astype(np.float64), exact[6:8].astype(np.float64))
    qm = np.round(q / res) * res
    np.testing.assert_allclose(obs[4:6], np.sin(qm), atol=1e-6)
    np.testing.assert_allclose(obs[6:8], np.cos(qm), atol=1e-6)
    assert np.all(np.abs(obs[4:6] - exact[4:6]) > 1e-4), "the reset angle must be quantised"
    # e/F moves by the quantisation error over F(0) = ρ0 = 0.2.
    np.testing.assert_allclose(obs[:2] - exact[:2], (qm - q) / 0.2, atol=1e-5)
    # Deterministic per seed, with encoder noise too.
    noisy = {"sensor": {**encoder["sensor"], "noise_std": 0.02}}
    a, _ = funnelbot.ScorbotEnv(config=noisy).reset(seed=3, options=options)
    b, _ = funnelbot.ScorbotEnv(config=noisy).reset(seed=3, options=options)
    c, _ = funnelbot.ScorbotEnv(config=noisy).reset(seed=4, options=options)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[:2], c[:2])
