"""`simulate`, `rollout_batch`, error mapping, and property tests of constructor args and reset options."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import funnelbot
from funnelbot import _core

ROOT = Path(__file__).resolve().parents[2]


def test_simulate_returns_numpy_trajectory_and_metrics() -> None:
    r = funnelbot.simulate(preset="paper-sim-pcc-k5", overrides=["sim.duration=0.5"])
    assert r.metrics["completed"] and r.metrics["breach"] is None
    tr = r.trajectory
    assert tr is not None and tr["t"].ndim == 1 and tr["q"].shape == (len(tr["t"]), 2)
    np.testing.assert_array_equal(tr["e"], tr["q"] - tr["qd"])
    assert "[controller]" in r.config_toml


def test_metrics_names_equal_the_cli() -> None:
    # `make test-py` builds the CLI from the same sources and names it; a stale binary would
    # compare two different versions, so nothing is guessed here.
    exe = os.environ.get("FUNNELBOT_SIMULATE")
    if exe is None:
        pytest.skip("set FUNNELBOT_SIMULATE to a simulate binary built from this checkout (make test-py does)")
    args = ["--preset", "paper-exp-sine-pcc", "--set", "sim.duration=0.2"]
    cli = json.loads(subprocess.run([str(exe), *args], check=True, capture_output=True, text=True).stdout)
    py = funnelbot.simulate(preset="paper-exp-sine-pcc", overrides=["sim.duration=0.2"]).metrics
    assert list(py) == list(cli)
    assert py == cli


def test_config_dict_and_path(tmp_path: Path) -> None:
    cfg = {"extends": "paper-sim-pcc-k5", "sim": {"duration": 0.3}, "controller": {"k": [7.0, 7.0]}}
    a = funnelbot.simulate(config=cfg)
    p = tmp_path / "c.toml"
    p.write_text('extends = "paper-sim-pcc-k5"\n[sim]\nduration = 0.3\n[controller]\nk = [7.0, 7.0]\n')
    b = funnelbot.simulate(config=p)
    assert a.metrics == b.metrics


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"preset": "nope"}, "unknown preset"),
        ({"preset": "paper-sim-pcc-k5", "overrides": ["sim.duration=-1"]}, "sim.duration"),
        ({"preset": "paper-sim-pcc-k5", "overrides": ["initial.error=[0.5, 0.0]"]}, "initial error"),
        ({"preset": "paper-sim-pcc-k5", "overrides": ["sim.nonsense=1"]}, "nonsense"),
        ({"preset": "paper-sim-pcc-k5", "torque_table": np.zeros((2, 3))}, "controller.kind"),
        ({"preset": "paper-sim-pcc-k5", "config": {"controller": {"kind": "open_loop"}}}, "torque_table"),
        ({"preset": "paper-sim-pcc-k5", "config": 5}, "config"),
    ],
)
def test_bad_input_is_value_error_naming_the_field(kwargs, field) -> None:
    with pytest.raises(ValueError, match=field):
        funnelbot.simulate(**kwargs)


def test_rollout_batch_matches_simulate_for_any_thread_count() -> None:
    configs = [{"overrides": [f"controller.k=[{k}, {k}]"]} for k in (5.0, 10.0, 20.0)]
    shared = dict(preset="paper-exp-sine-pcc", overrides=["sim.duration=0.3", "sim.log_period=0"])
    t1 = funnelbot.rollout_batch(configs, threads=1, **shared)
    t2 = funnelbot.rollout_batch(configs, threads=2, **shared)
    assert t1.rows == t2.rows and len(t1) == 3
    one = funnelbot.simulate(preset="paper-exp-sine-pcc", overrides=[*shared["overrides"], "controller.k=[20.0, 20.0]"])
    assert t1.rows[2] == one.metrics
    assert t1.columns["rms_torque_1"].shape == (3,) and not t1.columns["breached"].any()
    with pytest.raises(ValueError, match="config 1"):
        funnelbot.rollout_batch([{}, {"overrides": ["sim.duration=0"]}], **shared)


#: The controller's own funnel, narrower than the spec's: the rollout ends at its wall.
NARROW = 'controller.funnel={kind="symmetric", rho0=[0.1, 0.1], rho_inf=[0.001, 0.001], decay=[50.0, 50.0]}'

#: Rollouts that end each way a rollout can: completed, breached (the spec funnel; the
#: controller's own funnel), diverged on the lanes and off them (sampled adaptation blowing up;
#: the continuous integrator's step budget), and the other laws and funnels.
ENDINGS: list[dict[str, Any]] = [
    {"preset": "paper-exp-sine-pcc"},
    {"preset": "paper-exp-sine-pcc", "overrides": ["disturbance.scale=500"]},
    {"preset": "paper-exp-sine-pcc", "overrides": [NARROW]},
    {"preset": "paper-exp-sine-pcc", "overrides": ["controller.adaptation.gamma=1e300"]},
    {"preset": "paper-sim-pcc-k5", "overrides": ["controller.k=[1e8, 1e3]", "sim.duration=0.002"]},
    {"preset": "paper-exp-asym-pcc"},
    {"preset": "paper-exp-sine-smc"},
    {"preset": "paper-exp-circle-fsmc"},
]


def test_rollout_batch_matches_simulate_however_a_rollout_ends() -> None:
    """Each row of a batch is the metrics `simulate` gives of that config alone, to the type
    (also compared as JSON, where 1 and 1.0 differ), for rollouts that end every way."""
    shared = ["sim.duration=0.3", "sim.log_period=0"]
    table = funnelbot.rollout_batch(ENDINGS, overrides=shared, threads=1)
    endings = set()
    for item, row in zip(ENDINGS, table.rows, strict=True):
        one = funnelbot.simulate(preset=item["preset"], overrides=[*shared, *item.get("overrides", [])])
        assert row == one.metrics and json.dumps(row) == json.dumps(one.metrics), item
        breach, divergence = row["breach"], row["divergence"]
        endings.add("diverged" if divergence else breach["funnel"] if breach else "completed")
    assert endings == {"completed", "spec", "controller", "diverged"}, endings


def test_lane_instructions_match_the_cpu() -> None:
    """The lanes use AVX-512 where the CPU has pulp's x86-64-v4 level, else AVX2 with FMA (v3),
    else no vector instructions; checked against the flags /proc/cpuinfo lists (every x86 CPU
    with AVX2 also has LZCNT, which Linux lists as `abm`, so it is not asked for here)."""
    name = funnelbot.lane_instructions()
    assert name in ("avx512", "avx2", "scalar")
    cpuinfo = Path("/proc/cpuinfo")
    if os.uname().machine != "x86_64" or not cpuinfo.exists():
        return
    lines = [line for line in cpuinfo.read_text().splitlines() if line.startswith("flags")]
    flags = set(lines[0].split(":", 1)[1].split()) if lines else set()
    v3 = {"avx", "avx2", "fma", "bmi1", "bmi2", "popcnt"}
    v4 = v3 | {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"}
    expected = "avx512" if v4 <= flags else "avx2" if v3 <= flags else "scalar"
    assert name == expected, (name, sorted(f for f in flags if f.startswith(("avx", "fma", "bmi"))))


# --- property tests ---------------------------------------------------------------------------

finite = st.floats(-10, 10, allow_nan=False)
anyfloat = st.one_of(st.floats(-5, 5), st.just(math.nan), st.just(math.inf), st.just(0.0))
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(
    mode=st.sampled_from(["residual", "gains", "torque"]),
    agent_period=st.sampled_from([0.001, 0.005, 0.01, 0.0105, 0.0, -0.01, math.nan]),
    episode_duration=st.sampled_from([0.02, 1.0, 0.0, -1.0, math.inf]),
    torque_scale=st.one_of(anyfloat, st.tuples(anyfloat, anyfloat)),
    bounds=st.one_of(st.none(), st.tuples(anyfloat, anyfloat)),
    w=st.tuples(anyfloat, anyfloat, anyfloat, anyfloat),
)
def test_constructor_args_accepted_or_value_error(mode, agent_period, episode_duration, torque_scale, bounds, w):
    try:
        env = funnelbot.ScorbotEnv(
            mode=mode, agent_period=agent_period, episode_duration=episode_duration, torque_scale=torque_scale,
            c_bounds=bounds, k_bounds=bounds, w_track=w[0], w_torque=w[1], w_rate=w[2], w_breach=w[3],
        )
    except ValueError:
        return
    obs, _ = env.reset(seed=0)
    assert np.all(np.isfinite(obs))
    obs, r, *_ = env.step(np.ones(env.action_space.shape, np.float32))
    assert np.all(np.isfinite(obs)) and math.isfinite(r)


pair = st.one_of(anyfloat, st.lists(anyfloat, min_size=1, max_size=3))
OPTION = {
    "initial_error": st.one_of(st.floats(-0.3, 0.3), st.lists(st.floats(-0.3, 0.3), min_size=2, max_size=2), pair),
    "payload": anyfloat,
    "friction_scale": pair,
    "mass_scale": pair,
    "inertia_scale": pair,
    "disturbance_scale": anyfloat,
    "reference_amplitude_scale": anyfloat,
    "reference_frequency_scale": anyfloat,
    "encoder_noise": st.one_of(st.floats(0, 1e-3), anyfloat),
    "bogus": st.just(1.0),
}


@SETTINGS
@given(options=st.dictionaries(st.sampled_from(list(OPTION)), st.just(None), max_size=4).flatmap(
    lambda d: st.fixed_dictionaries({k: OPTION[k] for k in d})))
def test_reset_options_accepted_or_value_error(options) -> None:
    env = funnelbot.ScorbotEnv()
    try:
        obs, _ = env.reset(seed=0, options=options)
    except ValueError:
        obs, _ = env.reset(seed=0)  # the env stays usable
        return
    assert np.all(np.isfinite(obs))
    for _ in range(3):
        obs, r, te, tr, _ = env.step(np.zeros(2, np.float32))
        assert np.all(np.isfinite(obs)) and math.isfinite(r)
        if te or tr:
            break


@SETTINGS
@given(randomize=st.dictionaries(
    st.sampled_from(["payload", "friction_scale", "mass_scale", "disturbance_scale", "initial_error",
                     "encoder_noise", "encoder_resolution", "reference_offset", "substeps", "nope"]),
    st.one_of(anyfloat, st.tuples(anyfloat, anyfloat), st.tuples(st.integers(-2, 20), st.integers(-2, 20)),
              st.lists(anyfloat, max_size=3), st.text(max_size=2)), max_size=3))
def test_randomize_box_accepted_or_value_error(randomize) -> None:
    try:
        env = funnelbot.ScorbotEnv(randomize=randomize)
        obs, _ = env.reset(seed=1)
    except ValueError:
        return
    assert np.all(np.isfinite(obs))


def test_specific_rejections() -> None:
    env = funnelbot.ScorbotEnv()
    for options, field in [
        ({"payload": -1.0}, "payload"),
        ({"initial_error": [0.5, 0.0]}, "initial error"),
        ({"friction_scale": math.nan}, "friction_scale"),
        ({"nope": 1}, "nope"),
    ]:
        with pytest.raises(ValueError, match=field):
            env.reset(seed=0, options=options)
    with pytest.raises(ValueError, match="mode"):
        funnelbot.ScorbotEnv(mode="fly")
    with pytest.raises(ValueError, match="agent_period"):
        funnelbot.ScorbotEnv(agent_period=0.0015)
    with pytest.raises(ValueError, match="pcc"):
        funnelbot.ScorbotEnv(mode="gains", preset="paper-exp-sine-smc")
    with pytest.raises(ValueError, match="sim.mode"):
        funnelbot.ScorbotEnv(preset="paper-sim-pcc-k5")


def test_episode_options_come_from_the_core() -> None:
    """The option list is the Rust `Deviation`'s; the old name `sensor_noise_std` of
    `encoder_noise` is not an alias: it is refused with a ValueError naming the new name, by
    `reset(options=...)`, by `randomize=` and by the core itself."""
    from funnelbot import _common

    assert _common.EPISODE_OPTIONS == tuple(name for name, _ in _core.episode_options())
    assert "encoder_noise" in _common.EPISODE_OPTIONS and "sensor_noise_std" not in _common.EPISODE_OPTIONS
    renamed = r"`encoder_noise` \(renamed; the old name is not read\)"
    env = funnelbot.ScorbotEnv()
    with pytest.raises(ValueError, match=renamed):
        env.reset(seed=4, options={"sensor_noise_std": 1e-4})
    obs, _ = env.reset(seed=4, options={"encoder_noise": 1e-4})  # the env stays usable
    assert np.all(np.isfinite(obs))
    with pytest.raises(ValueError, match=renamed):
        funnelbot.ScorbotEnv(randomize={"sensor_noise_std": [0.0, 1e-4]})
    with pytest.raises(ValueError, match=renamed):
        funnelbot.ScorbotVecEnv(num_envs=2, randomize={"sensor_noise_std": [0.0, 1e-4]})
    with pytest.raises(ValueError, match=renamed):
        _core.check_renamed_option("sensor_noise_std")
    for name in ("encoder_noise", "bogus"):
        assert _core.check_renamed_option(name) is None
    # The core refuses it too, past the Python checks.
    core = _common.build_core(1, _common.DEFAULT_SETTINGS)
    mask, out = np.ones(1, bool), np.zeros((1, _core.OBS_DIM), np.float32)
    with pytest.raises(ValueError, match=renamed):
        core.reset(mask, [{"seed": 0, "sensor_noise_std": 1e-4}], out)
    with pytest.raises(ValueError, match="unknown episode option `bogus`"):
        core.reset(mask, [{"seed": 0, "bogus": 1.0}], out)
