"""`funnelbot.ArmEnv` / `ArmVecEnv`: Gymnasium envs of any serial arm, spaces sized by its joint
count. Both checkers pass for 1, 2 and 6 joints in every mode; equal seeds give equal episodes;
an absurd episode ends as a divergence with finite outputs; bad input is a `ValueError` naming
the argument; the vector env's sub-env i is the single env seeded s + i."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode

import funnelbot
from funnelbot import ArmEnv, ArmVecEnv

MODES = ("residual", "gains", "torque")
SHORT = 0.2  # s per episode: 20 agent steps


def planar_arm(n: int) -> dict[str, Any]:
    """A geared planar arm of n links turning about vertical axes (gravity along the joint axes:
    no weight to hold) under PCC, which tracks inside its funnel (env/tests/arm.rs)."""
    link = {
        "dh": {"a": 0.2},
        "mass": 1.0,
        "com": [-0.1, 0.0, 0.0],
        "inertia": [[0.002, 0.0, 0.0], [0.0, 0.004, 0.0], [0.0, 0.0, 0.004]],
        "viscous_friction": 0.1,
        "gear_ratio": 100.0,
        "rotor_inertia": 1e-4,
    }
    return {
        "chain": {"gravity": [0.0, 0.0, -9.81], "reflect_rotor_inertia": True, "links": [link] * n},
        "controller": {
            "kind": "pcc",
            "c": [5.0] * n,
            "k": [20.0] * n,
            "adaptation": {"gamma": 1.0, "eta": 0.001, "eta_sigma": 0.2, "eta_sigma_prime": 0.1},
        },
        "funnel": {"kind": "symmetric", "rho0": [0.2] * n, "rho_inf": [0.02] * n, "decay": [1.0] * n},
        "reference": {"kind": "sine", "amplitude": [0.2] * n, "omega": [2.0] * n, "offset": [0.3] * n},
        "initial": {"error": [0.05] * n},
    }


NOISY = {"sensor": {"kind": "encoder", "resolution": 1e-4, "velocity_cutoff_hz": 200.0, "noise_std": 1e-3}}


def arm_kwargs(n: int) -> dict[str, Any]:
    """An n-joint env: the PUMA 560 preset for 6, the planar arm otherwise."""
    if n == 6:
        return {"preset": "puma560-pcc"}
    return {"preset": None, "config": planar_arm(n)}


def make(n: int, mode: str = "residual", **kw: Any) -> ArmEnv:
    return ArmEnv(**{"mode": mode, "episode_duration": SHORT, **arm_kwargs(n), **kw})


@pytest.mark.parametrize("n", [1, 2, 6])
@pytest.mark.parametrize("mode", MODES)
def test_both_checkers_pass(n: int, mode: str) -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env_id = {v: k for k, v in funnelbot.ARM_ENV_IDS.items()}[mode]
    env = gymnasium.make(env_id, episode_duration=SHORT, **arm_kwargs(n))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker's warning is a failure here
        gym_check_env(env.unwrapped)
    sb3_check_env(env, warn=True)
    env.close()
    env.close()  # twice is fine


@pytest.mark.parametrize("n", [1, 2, 6])
def test_spaces_are_sized_by_the_joint_count(n: int) -> None:
    for mode, dim in (("residual", n), ("gains", 2 * n), ("torque", n)):
        env = make(n, mode)
        assert env.n_joints == n
        assert env.action_space.shape == (dim,) and env.action_space.dtype == np.float32
        assert env.observation_space.shape == (5 * n + 1,) and env.observation_space.dtype == np.float32
        assert len(env.obs_names) == 5 * n + 1 and env.obs_names[-1] == "time_fraction"
        assert env.obs_names[:n] == [f"e_over_f_{i}" for i in range(1, n + 1)]
        obs, _ = env.reset(seed=0)
        assert obs.shape == (5 * n + 1,) and obs.dtype == np.float32
        # e/F of the initial error 0.05 in a funnel of 0.2 at t = 0; no time elapsed.
        np.testing.assert_allclose(obs[:n], 0.25 if n != 6 else np.array([1, -1, 1, -1, 1, -1]) * 0.25, rtol=1e-6)
        assert obs[-1] == 0.0


def run(env: ArmEnv, seed: int, steps: int, action_seed: int = 7) -> list[Any]:
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    out: list[Any] = [obs]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        out.append((obs, r, term, trunc, {k: v for k, v in info.items() if not isinstance(v, dict)}))
        if term or trunc:
            break
    return out


def same(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return bool(a == b)


@pytest.mark.parametrize("mode", MODES)
def test_equal_seeds_give_identical_episodes_and_the_seed_drives_the_noise(mode: str) -> None:
    kw: dict[str, Any] = {"config": {**planar_arm(2), **NOISY}, "preset": None}
    a = run(ArmEnv(mode=mode, episode_duration=SHORT, **kw), seed=3, steps=30)
    b = run(ArmEnv(mode=mode, episode_duration=SHORT, **kw), seed=3, steps=30)
    assert same(a, b)
    c = run(ArmEnv(mode=mode, episode_duration=SHORT, **kw), seed=4, steps=30)
    assert not same(a, c)


def test_the_reward_is_the_sum_of_its_terms_and_the_episode_is_truncated_at_its_end() -> None:
    env = make(6, "residual", w_rate=0.5)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for k in range(20):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.2, 0.2, 6))
        assert type(r) is float and type(term) is bool and type(trunc) is bool
        assert r == ((info["reward_track"] + info["reward_torque"]) + info["reward_rate"]) + info["reward_breach"]
        assert info["reward_rate"] < 0.0 and info["cost"] == 0.0 and not term
        assert np.all(info["constraint_values"] < 0.0)
        assert info["q"].shape == (6,) and info["torque_rms"].shape == (6,)
        assert trunc == (k == 19), k
    assert abs(info["t"] - SHORT) < 1e-12 and abs(float(obs[-1]) - 1.0) < 1e-6
    with pytest.raises(ValueError, match="reset"):
        env.step(np.zeros(6))


def test_an_unactuated_puma_leaves_its_funnel_a_terminal_breach_with_its_cost() -> None:
    env = ArmEnv(mode="torque", episode_duration=2.0, w_breach=10.0)
    env.reset(seed=0)
    for _ in range(200):
        obs, r, term, trunc, info = env.step(np.zeros(6))
        if term:
            break
    assert term and not trunc
    assert info["breach"]["funnel"] == "spec" and 1 <= info["breach"]["joint"] <= 6
    assert info["cost"] == 1.0 and info["constraint_violation"] == 1 and info["reward_breach"] == -10.0
    assert np.all(np.isfinite(obs)) and np.isfinite(r)


def test_gains_held_at_the_configs_values_give_the_configs_episode() -> None:
    base = make(6, "residual")
    held = make(6, "gains", c_bounds=(5.0, 5.0), k_bounds=(50.0, 50.0))
    base.reset(seed=1)
    held.reset(seed=1)
    for _ in range(20):
        o1, _, _, _, i1 = base.step(np.zeros(6))
        o2, _, _, _, i2 = held.step(np.full(12, 0.3))
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(i1["q"], i2["q"])
        np.testing.assert_array_equal(i2["gain_k"], np.full(6, 50.0))
    assert held.core.gain_bounds() == ([[5.0, 5.0]] * 6, [[50.0, 50.0]] * 6)


def test_gains_map_log_uniformly_into_their_bounds() -> None:
    env = make(2, "gains", c_bounds=[(1.0, 4.0), (2.0, 8.0)], k_bounds=(10.0, 40.0))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-1.0, 0.0, 1.0, 0.0]))
    np.testing.assert_allclose(info["gain_c"], [1.0, 4.0], rtol=1e-12)
    np.testing.assert_allclose(info["gain_k"], [40.0, 20.0], rtol=1e-12)
    # Clipped to [-1, 1].
    _, _, _, _, info = env.step(np.array([-5.0, 9.0, 1.0, 0.0]))
    np.testing.assert_allclose(info["gain_c"], [1.0, 8.0], rtol=1e-12)


def finite_outputs(obs: np.ndarray, r: float, info: dict[str, Any]) -> None:
    assert np.all(np.isfinite(obs)) and np.isfinite(r)
    for k, v in info.items():
        if isinstance(v, dict):
            assert all(np.isfinite(x) for x in v.values() if isinstance(x, float)), (k, v)
        else:
            assert np.all(np.isfinite(v)), (k, v)


@pytest.mark.parametrize("n", [1, 6])
def test_absurd_gains_or_torques_end_as_a_divergence_with_finite_outputs(n: int) -> None:
    for env, action in (
        (make(n, "gains", k_bounds=(1e200, 1e200)), np.ones(2 * n)),
        (make(n, "torque", torque_scale=1e6), np.ones(n)),
        (make(n, "residual", torque_scale=[1e6] * n), -np.ones(n)),
    ):
        env.reset(seed=0)
        for _ in range(20):
            obs, r, term, trunc, info = env.step(action)
            finite_outputs(obs, float(r), info)
            if term:
                break
        assert term and not trunc, info
        assert "divergence" in info or "breach" in info or "joint_limit" in info, info
        assert info["reward_breach"] == -10.0


@pytest.mark.parametrize(
    ("kwargs", "action", "field"),
    [
        ({}, np.zeros(5), "action"),
        ({}, np.zeros((6, 1)), "action"),
        ({}, [0.0, 0.0, np.nan, 0.0, 0.0, 0.0], "action"),
        ({}, "zero", "action"),
    ],
)
def test_a_bad_action_is_a_value_error_naming_it(kwargs: dict[str, Any], action: Any, field: str) -> None:
    env = make(6, **kwargs)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=field):
        env.step(action)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"preset": "puma"}, "arm preset"),
        ({"preset": 3}, "preset"),
        ({"preset": None}, "preset"),
        ({"torque_scale": [1.0, 2.0, 3.0]}, "torque_scale"),
        ({"torque_scale": -1.0}, r"torque_scale\[1\]"),
        ({"torque_scale": "big"}, "torque_scale"),
        ({"mode": "gains", "c_bounds": (2.0, 1.0)}, r"c_bounds\[1\]"),
        ({"mode": "gains", "k_bounds": [(1.0, 2.0)] * 5}, "k_bounds"),
        ({"mode": "gains", "k_bounds": (1.0, 2.0, 3.0)}, "k_bounds"),
        ({"mode": "walk"}, "mode"),
        ({"agent_period": 0.0105}, "agent_period"),
        ({"agent_period": float("nan")}, "agent_period"),
        ({"episode_duration": -1.0}, "episode_duration"),
        ({"w_track": -1.0}, "w_track"),
        ({"overrides": ["controller.k[7]=3"]}, "controller.k"),
        ({"overrides": "sim.seed=1"}, "overrides"),
        ({"config": {"initial": {"error": [0.5] * 6}}}, "initial"),
        ({"threads": 0}, "threads"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_settings_are_value_errors_naming_the_argument(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        make(6, **{"mode": "residual", **kwargs})


def test_gains_mode_needs_a_pcc() -> None:
    cfg = planar_arm(1)
    cfg["controller"] = {"kind": "smc", "c": [5.0], "k": [20.0], "adaptation": cfg["controller"]["adaptation"]}
    make(1, "residual", config=cfg).reset(seed=0)
    with pytest.raises(ValueError, match=r"controller\.kind.*pcc"):
        make(1, "gains", config=cfg)


def test_reset_options_set_the_initial_error_and_refuse_unknown_keys() -> None:
    env = make(2)
    obs, _ = env.reset(seed=0, options={"initial_error": [0.1, -0.02]})
    np.testing.assert_allclose(obs[:2], [0.5, -0.1], rtol=1e-6)
    with pytest.raises(ValueError, match="initial_error"):
        env.reset(options={"initial_error": [0.1, 0.1, 0.1]})
    with pytest.raises(ValueError, match="initial.error"):
        env.reset(options={"initial_error": 0.5})  # outside the funnel of 0.2
    with pytest.raises(ValueError, match="payload"):
        env.reset(options={"payload": 1.0})


def test_the_registered_ids_make_the_env_and_its_vector_env() -> None:
    for env_id, mode in funnelbot.ARM_ENV_IDS.items():
        env = gymnasium.make(env_id, episode_duration=SHORT)
        assert env.spec is not None and env.spec.max_episode_steps == funnelbot.MAX_EPISODE_STEPS
        assert isinstance(env.unwrapped, ArmEnv) and env.unwrapped.mode == mode
        assert env.action_space.shape == ((12,) if mode == "gains" else (6,))
        env.reset(seed=0)
        env.step(env.action_space.sample())
        venv = gymnasium.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", episode_duration=SHORT)
        assert isinstance(venv, ArmVecEnv) and venv.observation_space.shape == (2, 31)


def test_sub_env_i_is_the_single_env_seeded_s_plus_i() -> None:
    kw: dict[str, Any] = {"config": {**planar_arm(2), **NOISY}, "preset": None, "episode_duration": SHORT}
    venv = ArmVecEnv(num_envs=3, threads=2, **kw)
    singles = [ArmEnv(**kw) for _ in range(3)]
    obs, _ = venv.reset(seed=10)
    for i, env in enumerate(singles):
        o, _ = env.reset(seed=10 + i)
        np.testing.assert_array_equal(obs[i], o)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(-1, 1, (3, 2))
        obs, rew, term, trunc, infos = venv.step(a)
        for i, env in enumerate(singles):
            o, r, te, tr, info = env.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r and term[i] == te and trunc[i] == tr
            np.testing.assert_array_equal(infos["q"][i], info["q"])
        assert infos["_q"].all()


@pytest.mark.parametrize("autoreset_mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_the_vector_env_autoresets_as_gymnasium_says(autoreset_mode: AutoresetMode) -> None:
    venv = ArmVecEnv(num_envs=2, autoreset_mode=autoreset_mode, max_episode_steps=3, **arm_kwargs(2),
                     episode_duration=SHORT)
    venv.reset(seed=0)
    for _ in range(2):
        _, _, _, trunc, _ = venv.step(np.zeros((2, 2)))
        assert not trunc.any()
    obs, _, term, trunc, infos = venv.step(np.zeros((2, 2)))
    assert trunc.all() and not term.any()
    if autoreset_mode == AutoresetMode.NEXT_STEP:
        first, _ = ArmEnv(**arm_kwargs(2), episode_duration=SHORT).reset(seed=0)
        obs, rew, term, trunc, _ = venv.step(np.ones((2, 2)))  # ignored: this step resets
        np.testing.assert_array_equal(obs[0], first)
        assert (rew == 0.0).all() and not term.any() and not trunc.any()
    elif autoreset_mode == AutoresetMode.SAME_STEP:
        assert infos["_final_obs"].all() and infos["final_info"]["t"][0] == pytest.approx(0.03)
        assert obs[:, -1].tolist() == [0.0, 0.0]  # the new episodes' first observations
    else:
        with pytest.raises(ValueError, match="reset"):
            venv.step(np.zeros((2, 2)))
        venv.reset(options={"reset_mask": np.array([True, False])})
        with pytest.raises(ValueError, match=r"\[1\]"):
            venv.step(np.zeros((2, 2)))


def test_the_vector_env_refuses_bad_input_naming_it() -> None:
    venv = ArmVecEnv(num_envs=2, **arm_kwargs(1), episode_duration=SHORT)
    with pytest.raises(ValueError, match="reset"):
        venv.step(np.zeros((2, 1)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        venv.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="num_envs"):
        ArmVecEnv(num_envs=0)


def test_randomize_draws_the_tuners_box_one_dimension_per_joint_and_applies_it() -> None:
    """`randomize` is the tuner's box around the n-joint arm: u ~ U[0,1]^d from `np_random`
    mapped by `Uncertainty::at_arm` (the same point `arm_box_point` gives for that u), and the
    drawn point changes the episode (a heavier arm needs other torques)."""
    box = {"mass_scale": [0.5, 2.0], "payload": [0.0, 2.0], "initial_error": 0.02}
    env = make(6, randomize=box)
    _, info = env.reset(seed=3)
    params = info["episode_params"]
    assert len(params["mass_scale"]) == 6 and len(params["initial_error"]) == 6
    assert all(0.5 <= m <= 2.0 for m in params["mass_scale"]) and 0.0 <= params["payload"] <= 2.0
    assert info["sim_seed"] == params["seed"]
    # The same point, from the same generator state and the Rust box directly.
    dims = funnelbot._core.box_dimensions(env._box.json, 6)
    assert len(dims) == 6 + 6 + 1 + 1  # mass_scale[1..6], initial_error[1..6], payload, seed
    u = np.random.default_rng(3).random(len(dims))
    direct = __import__("json").loads(funnelbot._core.arm_box_point(env._box.json, 6, u.tolist()))
    assert direct == params
    # The deviation reaches the plant: the same action, other torques than the nominal arm's.
    nominal = make(6)
    nominal.reset(seed=3, options={"initial_error": params["initial_error"]})
    a = np.zeros(6, np.float32)
    _, _, _, _, i1 = env.step(a)
    _, _, _, _, i0 = nominal.step(a)
    assert not np.array_equal(i1["torque_rms"], i0["torque_rms"])
    # Reproducible, and another seed draws another point.
    assert make(6, randomize=box).reset(seed=3)[1]["episode_params"] == params
    assert make(6, randomize=box).reset(seed=4)[1]["episode_params"] != params


def test_randomize_keeps_the_configs_initial_error_unless_the_box_or_the_options_set_it() -> None:
    env = make(2, randomize={"friction_scale": [0.5, 2.0]})
    _, info = env.reset(seed=0)
    assert info["episode_params"]["initial_error"] is None
    plain = make(2)
    o0, _ = plain.reset(seed=0)
    o1, _ = env.reset(seed=0)
    # The reset observation is the true initial state: the config's initial error in both.
    np.testing.assert_array_equal(o0[:2], o1[:2])
    o2, info = env.reset(seed=0, options={"initial_error": 0.01})
    assert not np.array_equal(o2[:2], o1[:2])


def test_the_randomized_vector_env_is_the_single_env_seeded_s_plus_i() -> None:
    kw: dict[str, Any] = {
        "config": planar_arm(3),
        "preset": None,
        "episode_duration": SHORT,
        "randomize": "default",
    }
    venv = ArmVecEnv(num_envs=2, threads=2, **kw)
    obs, infos = venv.reset(seed=7)
    for i in range(2):
        o, info = ArmEnv(**kw).reset(seed=7 + i)
        np.testing.assert_array_equal(obs[i], o)
        assert infos["episode_params"]["mass_scale"][i] == info["episode_params"]["mass_scale"]


@pytest.mark.parametrize(
    ("randomize", "field"),
    [
        ({"mass_scale": [0.0, 2.0]}, "randomize.mass_scale"),
        ({"mass_scael": [1.0, 2.0]}, "mass_scael"),
        ("wide", "randomize"),
        ({"payload": "heavy"}, "randomize.payload"),
    ],
)
def test_a_bad_randomize_is_a_value_error_naming_it(randomize: Any, field: str) -> None:
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make(2, randomize=randomize)
