"""Hostile input through the Python API (issue 14): deep paths, absurd episodes, unbounded
resources, odd buffers and weak messages, then hypothesis over constructors, reset options and
actions. Every case ends in a ValueError/TypeError naming the field, or in finite outputs."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import funnelbot
from funnelbot import ScorbotEnv, ScorbotVecEnv
from funnelbot._common import EPISODE_OPTION_KINDS

PRESET = "paper-exp-sine-pcc"
SHORT = dict(agent_period=0.01, episode_duration=0.2)
#: Five steps: the fuzzing runs many episodes.
TINY = dict(agent_period=0.01, episode_duration=0.05)


def all_finite(x) -> bool:
    """Every number inside `x` (a number, array, or nested dict/list of them) is finite."""
    if isinstance(x, dict):
        return all(all_finite(v) for v in x.values())
    if isinstance(x, (list, tuple)):
        return all(all_finite(v) for v in x)
    if isinstance(x, str) or x is None:
        return True
    arr = np.asarray(x)
    if arr.dtype.kind in "OUS":  # an array of names (a breach's funnel) or of dicts
        return all(all_finite(v) for v in arr.ravel().tolist())
    return bool(np.all(np.isfinite(np.asarray(x, dtype=np.float64))))


# ---------------------------------------------------------------------------------------------
# Item 1: a deep dotted path must not crash the interpreter (run in a subprocess: on main it
# segfaulted, which would kill pytest itself)
# ---------------------------------------------------------------------------------------------

DEEP_SCRIPT = textwrap.dedent(
    """
    import gymnasium, funnelbot
    deep = ".".join(["a"] * 50000) + "=1"
    nested = {}
    for _ in range(20):
        nested = {"a": {"b": 1, "c": nested}}
    calls = {
        "simulate": lambda: funnelbot.simulate("paper-exp-sine-pcc", overrides=[deep]),
        "make": lambda: gymnasium.make("funnelbot/ScorbotResidual-v0", overrides=[deep]),
        "rollout_batch": lambda: funnelbot.rollout_batch([{"overrides": [deep]}], preset="paper-exp-sine-pcc"),
        "config dict": lambda: funnelbot.simulate("paper-exp-sine-pcc", config=nested),
    }
    for name, call in calls.items():
        try:
            call()
        except ValueError as e:
            assert "at most 32 keys" in str(e), (name, str(e)[:300])
            print(name, "refused")
        else:
            raise SystemExit(f"{name}: accepted a 50000-key path")
    """
)


def test_a_deep_path_is_refused_everywhere_without_a_crash():
    out = subprocess.run([sys.executable, "-c", DEEP_SCRIPT], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, f"exit {out.returncode}: {out.stderr[-2000:]}"
    assert out.stdout.split("\n").count("simulate refused") == 1, out.stdout


# ---------------------------------------------------------------------------------------------
# Item 4: no NaN/inf reaches users
# ---------------------------------------------------------------------------------------------


def run_to_end(env, options=None, action=None):
    obs, info = env.reset(seed=0, options=options)
    assert all_finite(obs) and all_finite(info)
    a = np.zeros(env.action_space.shape) if action is None else action
    steps = 0
    while True:
        obs, r, te, tr, info = env.step(a)
        steps += 1
        assert all_finite(obs), obs
        assert math.isfinite(r), r
        assert all_finite(info), info
        if te or tr:
            return te, info, steps


@pytest.mark.parametrize("options", [{"disturbance_scale": 1e12}, {"payload": 1e300}])
def test_absurd_reset_options_end_in_a_divergence_with_finite_outputs(options):
    env = ScorbotEnv(mode="residual", preset=PRESET, **SHORT)
    terminated, info, _ = run_to_end(env, options)
    assert terminated and "divergence" in info, info
    assert info["divergence"]["reason"]


@pytest.mark.parametrize("options", [{"disturbance_scale": 1e12}, {"payload": 1e300}])
def test_absurd_reset_options_in_the_vector_env(options):
    env = ScorbotVecEnv(num_envs=2, mode="residual", preset=PRESET, **SHORT)
    obs, _ = env.reset(seed=1, options=options)
    for _ in range(25):
        obs, r, te, tr, info = env.step(np.zeros((2, 2)))
        assert all_finite(obs) and all_finite(r) and all_finite(info), info
        if te.all():
            break
    assert te.all(), te


def test_huge_gains_end_in_a_divergence():
    env = ScorbotEnv(mode="gains", preset=PRESET, c_bounds=(1e200, 1e200), **SHORT)
    terminated, info, _ = run_to_end(env)
    assert terminated and "divergence" in info, info


def test_a_huge_torque_scale_is_refused():
    with pytest.raises(ValueError, match=r"torque_scale\[1\].*≤ 1000000"):
        ScorbotEnv(mode="torque", preset=PRESET, overrides=["actuator.kind=ideal"], torque_scale=1e160)


def test_a_reference_that_overflows_is_refused():
    with pytest.raises(ValueError, match=r"`reference` = .*lower the amplitude, frequency or offset"):
        funnelbot.simulate(PRESET, overrides=["reference.omega=[1e200,1e200]"])


def test_a_diverging_simulation_returns_a_finite_trajectory():
    overrides = ["sim.duration=1", "sim.log_period=0.001", "controller.adaptation.gamma=1e300"]
    res = funnelbot.simulate(PRESET, overrides=overrides)
    assert res.metrics["divergence"] is not None, res.metrics
    assert res.trajectory is not None and len(res.trajectory["t"]) > 0
    for name, col in res.trajectory.items():
        assert np.all(np.isfinite(col)), name


def simulate_cli() -> str:
    exe = os.environ.get("FUNNELBOT_SIMULATE")
    if not exe:
        pytest.skip("set FUNNELBOT_SIMULATE to a simulate binary built from this checkout (make test-py does)")
    return exe


def test_the_trajectory_csv_of_a_diverging_run_is_finite(tmp_path: Path):
    out = tmp_path / "traj.csv"
    args = ["--preset", PRESET, "--set", "sim.duration=1", "--set", "controller.adaptation.gamma=1e300"]
    run = subprocess.run([simulate_cli(), *args, "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    rows = out.read_text().strip().split("\n")
    assert len(rows) > 1
    last = rows[-1].split(",")
    assert all(math.isfinite(float(x)) for x in last if x), rows[-1]


@pytest.mark.parametrize("make_path", [lambda d: d / "missing.toml", lambda d: d])
def test_config_file_errors_exit_2_with_the_path(tmp_path: Path, make_path):
    path = make_path(tmp_path)
    run = subprocess.run([simulate_cli(), "--config", str(path)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2, (run.returncode, run.stderr)
    assert str(path) in run.stderr and "expected a TOML config file" in run.stderr, run.stderr


# ---------------------------------------------------------------------------------------------
# Items 7 and 8: resources, buffers, gain bounds
# ---------------------------------------------------------------------------------------------


def test_threads_are_bounded():
    assert funnelbot._core.MAX_THREADS == 1024
    with pytest.raises(ValueError, match=r"`threads` = 100000: expected an integer in 0..=1024"):
        funnelbot.rollout_batch(1, preset=PRESET, overrides=["sim.duration=0.01"], threads=100000)
    with pytest.raises(ValueError, match=r"`threads` = 100000"):
        ScorbotEnv(preset=PRESET, threads=100000, **SHORT)
    env = ScorbotVecEnv(num_envs=2, preset=PRESET, **SHORT)
    with pytest.raises(ValueError, match=r"`threads` = 5000"):
        env.set_threads(5000)


def test_ticks_per_step_and_per_episode_are_bounded():
    with pytest.raises(ValueError, match=r"agent_period.*at most 1000000 ticks.*sim.sample_period"):
        ScorbotEnv(preset=PRESET, agent_period=1e9, episode_duration=1e9)
    with pytest.raises(ValueError, match=r"episode_duration.*at most 1000000000 ticks"):
        ScorbotEnv(preset=PRESET, agent_period=0.01, episode_duration=1e9)


def test_core_refuses_non_c_contiguous_buffers():
    env = ScorbotVecEnv(num_envs=3, preset=PRESET, **SHORT)
    core = env.core
    obs = np.asfortranarray(np.zeros((3, funnelbot._core.OBS_DIM), np.float32))
    mask = np.ones(3, bool)
    eps = [{"seed": i} for i in range(3)]
    with pytest.raises(ValueError, match="`obs` is not C-contiguous"):
        core.reset(mask, eps, obs)
    good = np.zeros((3, funnelbot._core.OBS_DIM), np.float32)
    core.reset(mask, eps, good)
    with pytest.raises(ValueError, match="`obs` is not C-contiguous"):
        core.step(np.zeros((3, 2)), np.zeros(3, bool), obs)
    strided = np.zeros(6, bool)[::2]
    with pytest.raises(ValueError, match="`skip` is not C-contiguous"):
        core.step(np.zeros((3, 2)), strided, good)
    # A Fortran-ordered action array is read by index, so it gives the same step as a C one.
    a = np.asfortranarray(np.array([[0.1, -0.2], [0.3, 0.4], [-0.5, 0.6]]))
    twin = ScorbotVecEnv(num_envs=3, preset=PRESET, **SHORT).core
    other = np.zeros_like(good)
    twin.reset(mask, eps, other)
    r1 = core.step(a, np.zeros(3, bool), good)[0]
    r2 = twin.step(np.ascontiguousarray(a), np.zeros(3, bool), other)[0]
    assert np.array_equal(r1, r2) and np.array_equal(good, other)


def test_gain_bounds_whose_interpolation_overflows_are_refused():
    with pytest.raises(ValueError, match=r"c_bounds\[1\].*high / low finite"):
        ScorbotEnv(mode="gains", preset=PRESET, c_bounds=(1e-300, 1e300), **SHORT)


# ---------------------------------------------------------------------------------------------
# Item 9: messages
# ---------------------------------------------------------------------------------------------


def test_controller_errors_name_the_full_path():
    with pytest.raises(ValueError, match=r"`controller\.k`: invalid length 3"):
        funnelbot.simulate(PRESET, overrides=["controller.k=[1,2,3]"])
    with pytest.raises(ValueError, match=r"`controller\.funnel`: missing field `kind`"):
        funnelbot.simulate(PRESET, overrides=["controller.funnel.rho0=[0.1,0.1]"])


def test_an_override_with_a_newline_is_refused():
    with pytest.raises(ValueError, match=r"`sim\.duration`.*no newline"):
        funnelbot.simulate(PRESET, overrides=["sim.duration=0.1\nsim.seed=3"])


# ---------------------------------------------------------------------------------------------
# Fuzzing (hypothesis): never a PanicException, never a NaN, errors name the field
# ---------------------------------------------------------------------------------------------

wild = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 1e-300, 1e300, 1e12, 1e160, 0.01, 1.0]),
)

CONSTRUCTOR_FIELDS = ("agent_period", "episode_duration", "torque_scale", "c_bounds", "k_bounds", "w_track", "threads")
FAST = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def refused_with_a_name(e: Exception, names) -> None:
    assert type(e) in (ValueError, TypeError, OverflowError), repr(e)
    assert any(n in str(e) for n in names), str(e)


@FAST
@given(
    mode=st.sampled_from(["residual", "gains", "torque"]),
    field=st.sampled_from(CONSTRUCTOR_FIELDS),
    value=wild,
)
def test_constructors_refuse_or_run_finite(mode, field, value):
    kwargs = dict(mode=mode, preset=PRESET, **TINY)
    if field in ("c_bounds", "k_bounds"):
        kwargs[field] = (value, abs(value) * 2 if math.isfinite(value) else value)
    elif field == "threads":
        kwargs[field] = int(value) if math.isfinite(value) else 10**30
    else:
        kwargs[field] = value
    try:
        env = ScorbotEnv(**kwargs)
    except BaseException as e:  # noqa: BLE001  (a PanicException is a BaseException)
        refused_with_a_name(e, (field, "threads", "sim.sample_period", "integer"))
        return
    run_to_end(env)


@FAST
@given(
    option=st.sampled_from([k for k, kind in EPISODE_OPTION_KINDS.items() if kind != "integer"]),
    value=wild,
    action=st.lists(st.floats(-3, 3), min_size=2, max_size=2),
)
def test_reset_options_and_actions_refuse_or_run_finite(option, value, action):
    env = ScorbotEnv(mode="residual", preset=PRESET, **TINY)
    try:
        env.reset(seed=0, options={option: value})
    except BaseException as e:  # noqa: BLE001
        refused_with_a_name(e, (option, "initial.error", "initial error", "sim.", "plant.", "reference"))
        return
    a = np.asarray(action)
    while True:
        obs, r, te, tr, info = env.step(a)
        assert all_finite(obs) and math.isfinite(r) and all_finite(info), (option, value, info)
        if te or tr:
            break


@FAST
@given(action=st.lists(wild, min_size=1, max_size=5))
def test_any_action_is_refused_or_stepped_finite(action):
    env = gymnasium.make("funnelbot/ScorbotGains-v0", preset=PRESET, **TINY)
    env.reset(seed=0)
    try:
        obs, r, te, tr, info = env.step(np.asarray(action))
    except BaseException as e:  # noqa: BLE001
        refused_with_a_name(e, ("action",))
        return
    assert len(action) == 4
    assert all_finite(obs) and math.isfinite(r) and all_finite(info)


def test_a_huge_num_envs_is_a_value_error_naming_it():
    """`num_envs` beyond what memory could hold (10**9 aborted the interpreter; larger values raised
    a PanicException) is refused naming the argument and its limit, through every entry point."""
    limit = funnelbot._core.MAX_NUM_ENVS
    for n in (0, -1, limit + 1, 10**9, 10**30, 2.5, True, "4"):
        with pytest.raises(ValueError, match=rf"`num_envs` = .*1\.\.={limit}"):
            ScorbotVecEnv(num_envs=n, preset=PRESET, **SHORT)
    with pytest.raises(ValueError, match="`num_envs`"):
        gymnasium.make_vec("funnelbot/ScorbotResidual-v0", num_envs=10**9, vectorization_mode="vector_entry_point")


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda: gymnasium.make("funnelbot/ScorbotResidual-v0", agent_period=10**400), "agent_period"),
        (lambda: gymnasium.make("funnelbot/ScorbotResidual-v0").reset(seed=0, options={"payload": 10**400}), "payload"),
        (lambda: gymnasium.make("funnelbot/ScorbotResidual-v0", preset=3), "preset"),
        (lambda: funnelbot.simulate(preset=5), "preset"),
        (lambda: funnelbot.rollout_batch(10**30, preset=PRESET), "configs"),
        (lambda: funnelbot.rollout_batch("x", preset=PRESET), "configs"),
        (lambda: funnelbot.rollout_batch([{"preset": 1}]), "configs[0].preset"),
        (lambda: gymnasium.make("funnelbot/ScorbotResidual-v0", render_size="big"), "render_size"),
        (lambda: gymnasium.make("funnelbot/ScorbotResidual-v0", render_size=(64, -1)), "render_size[1]"),
        (
            lambda: gymnasium.make_vec(
                "funnelbot/ScorbotResidual-v0", num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps="x"
            ),
            "max_episode_steps",
        ),
    ],
)
def test_bad_python_arguments_are_value_errors_naming_them_not_bare_type_or_overflow_errors(call, field):
    with pytest.raises(ValueError) as e:
        call()
    assert f"`{field}`" in str(e.value), str(e.value)
    assert len(str(e.value)) < 300, "a huge value is clipped in the message"


def test_the_command_line_hostile_suite_is_all_clear():
    """`experiments/scripts/hostile.py` (the CLIs, tune.toml, checkpoints, output directories, a
    few Python cases: one case per attack shape found so far) in CI: every case clear, none weak,
    crashed, NaN, lost or hung."""
    simulate = os.environ.get("FUNNELBOT_SIMULATE")
    if not simulate:
        pytest.skip("FUNNELBOT_SIMULATE (the dev build's binaries) is not set; `make test-py` sets it")
    script = Path(__file__).resolve().parents[2] / "experiments" / "scripts" / "hostile.py"
    run = subprocess.run(
        [sys.executable, str(script), "--bin-dir", str(Path(simulate).parent), "--python", sys.executable],
        capture_output=True, text=True, timeout=600,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    total = next(line for line in run.stdout.splitlines() if line.startswith("| **total**"))
    cells = [c.strip() for c in total.strip("|").split("|")]
    tried, clear = int(cells[1]), int(cells[2])
    assert tried >= 100 and clear == tried, total
