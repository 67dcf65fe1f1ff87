"""The step outputs the core builds in Rust, against a reference built in Python from the raw
step records (`Core.records()`, columns `Core.info_names()`); fresh objects per step; and every
kind of action input, accepted or refused with ValueError (never a panic)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import funnelbot
from funnelbot import _core
from conftest import WIDE

COL = {name: i for i, name in enumerate(_core.Core.info_names())}
PAIRS = ("constraint_values", "q", "dq", "e", "bound", "agent_torque", "gain_c", "gain_k", "torque_rms")
SCALARS = ("reward_track", "reward_torque", "reward_rate", "reward_breach", "cost", "t")

#: Velocity limit that the full-torque arm exceeds within a few steps: a divergence record.
DIVERGE = ["sim.max_velocity=0.5"]
#: With this limit, torque (1, 1) diverges on the second step and (0.3, 0) breaches on the ninth.
DIVERGE_OR_BREACH = ["sim.max_velocity=5.0"]


def reference_info(rec: np.ndarray, reason: str | None) -> dict[str, Any]:
    info: dict[str, Any] = {name: float(rec[COL[name]]) for name in SCALARS[:-1]}
    info["constraint_violation"] = int(rec[COL["constraint_violation"]])
    info["t"] = float(rec[COL["t"]])
    for name in PAIRS:
        c = COL[f"{name}_1"]
        info[name] = rec[c : c + 2].copy()
    if rec[COL["breach"]] > 0.5:
        info["breach"] = {
            "t": float(rec[COL["breach_t"]]),
            "joint": int(rec[COL["breach_joint"]]),
            "error": float(rec[COL["breach_error"]]),
            "bound": float(rec[COL["breach_bound"]]),
            "funnel": "spec" if rec[COL["breach_funnel"]] < 0.5 else "controller",
            "between_samples": bool(rec[COL["breach_between_samples"]] > 0.5),
        }
    if rec[COL["diverged"]] > 0.5:
        info["divergence"] = {
            "t": float(rec[COL["divergence_t"]]),
            "joint": int(rec[COL["divergence_joint"]]),
            "reason": reason or "",
        }
    return info


def reference_infos(rec: np.ndarray, mask: np.ndarray, reasons: list[str | None]) -> dict[str, Any]:
    infos: dict[str, Any] = {}
    for name in SCALARS:
        infos[name] = rec[:, COL[name]].copy()
        infos["_" + name] = mask.copy()
    infos["constraint_violation"] = rec[:, COL["constraint_violation"]].astype(np.int64)
    infos["_constraint_violation"] = mask.copy()
    for name in PAIRS:
        c = COL[f"{name}_1"]
        infos[name] = rec[:, c : c + 2].copy()
        infos["_" + name] = mask.copy()
    breach = mask & (rec[:, COL["breach"]] > 0.5)
    if breach.any():
        funnel = np.where(rec[:, COL["breach_funnel"]] < 0.5, "spec", "controller").astype(object)
        funnel[~breach] = None
        sub = {
            "t": rec[:, COL["breach_t"]].copy(),
            "joint": rec[:, COL["breach_joint"]].astype(np.int64),
            "error": rec[:, COL["breach_error"]].copy(),
            "bound": rec[:, COL["breach_bound"]].copy(),
            "funnel": funnel,
            "between_samples": rec[:, COL["breach_between_samples"]] > 0.5,
        }
        infos["breach"] = {**sub, **{"_" + k: breach.copy() for k in sub}}
        infos["_breach"] = breach
    diverged = mask & (rec[:, COL["diverged"]] > 0.5)
    if diverged.any():
        reason = np.array([r if d else None for r, d in zip(reasons, diverged)], dtype=object)
        sub = {
            "t": rec[:, COL["divergence_t"]].copy(),
            "joint": rec[:, COL["divergence_joint"]].astype(np.int64),
            "reason": reason,
        }
        infos["divergence"] = {**sub, **{"_" + k: diverged.copy() for k in sub}}
        infos["_divergence"] = diverged
    return infos


def assert_same(a: Any, b: Any, path: str = "info") -> None:
    """Equal keys in the same order, equal types and dtypes, bit-equal values."""
    assert type(a) is type(b), f"{path}: {type(a)} vs {type(b)}"
    if isinstance(a, dict):
        assert list(a) == list(b), f"{path}: keys {list(a)} vs {list(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, f"{path}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        if a.dtype == object:
            assert a.tolist() == b.tolist(), path
        else:
            np.testing.assert_array_equal(a, b, err_msg=path)
    else:
        assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)), f"{path}: {a!r} vs {b!r}"


@pytest.mark.parametrize(
    ("mode", "overrides", "action", "ends"),
    [
        ("residual", [], [0.3, -0.2], None),
        ("gains", [], [0.3, -0.2, 0.5, -1.0], None),
        ("torque", [], [1.0, -1.0], "breach"),
        ("torque", [*WIDE, *DIVERGE], [1.0, 1.0], "divergence"),
    ],
)
def test_single_env_info_equals_the_record(mode: str, overrides: list[str], action: list[float], ends) -> None:
    env = funnelbot.ScorbotEnv(mode=mode, overrides=overrides)
    env.reset(seed=2)
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(np.array(action, np.float32))
        rec = env.core.records()[0]
        assert_same(info, reference_info(rec, env.core.divergence_reason(0)))
        assert_same(env.core.info(0), info)
        assert reward == rec[COL["reward"]] and type(reward) is float
        assert terminated == (rec[COL["terminated"]] > 0.5) and type(terminated) is bool
        assert truncated == (rec[COL["truncated"]] > 0.5) and type(truncated) is bool
        assert obs.dtype == np.float32 and obs.shape == (24,)
        if terminated or truncated:
            break
    if ends is None:
        assert not terminated
    else:
        assert terminated and ends in info, info
    if ends == "divergence":
        assert "sim.max_velocity" in info["divergence"]["reason"]


@pytest.mark.parametrize("autoreset", list(AutoresetMode))
def test_vector_infos_equal_the_records(autoreset: AutoresetMode) -> None:
    """Sub-env 0 breaches, sub-env 1 diverges, sub-envs 2 and 3 are truncated by the time limit;
    with autoresets in between (skipped sub-envs: masks off, reward 0, zero records)."""
    venv = funnelbot.ScorbotVecEnv(
        num_envs=4, mode="torque", overrides=DIVERGE_OR_BREACH, max_episode_steps=12, autoreset_mode=autoreset,
    )
    venv.reset(seed=1)
    actions = np.array([[0.3, 0.0], [1.0, 1.0], [0.0, 0.0], [0.0, 0.0]], np.float32)
    seen: set[str] = set()
    for _ in range(30):
        obs, rewards, terminated, truncated, infos = venv.step(actions)
        rec = venv.core.records()
        stepped = infos["_t"]
        reasons = [venv.core.divergence_reason(i) for i in range(4)]
        if autoreset == AutoresetMode.SAME_STEP and "divergence" in infos:
            # The sub-env is already reset: its reason is gone from the core; check the text.
            reasons = list(infos["divergence"]["reason"])
            assert all("sim.max_velocity" in r for r in reasons if r is not None)
        expected = reference_infos(rec, stepped, reasons)
        got = {k: v for k, v in infos.items() if k in expected}
        assert_same(got, expected, "infos")
        np.testing.assert_array_equal(rewards, np.where(stepped, rec[:, COL["reward"]], 0.0))
        np.testing.assert_array_equal(terminated, stepped & (rec[:, COL["terminated"]] > 0.5))
        assert rewards.dtype == np.float64 and terminated.dtype == np.bool_ and truncated.dtype == np.bool_
        assert obs.dtype == np.float32 and obs.shape == (4, 24)
        seen.update(k for k in ("breach", "divergence", "episode_params", "final_info") if k in infos)
        if autoreset == AutoresetMode.DISABLED and (terminated | truncated).any():
            venv.reset(options={"reset_mask": terminated | truncated})
        if autoreset == AutoresetMode.SAME_STEP and "final_info" in infos:
            for i in np.flatnonzero(infos["_final_info"]):
                assert infos["final_info"]["_t"][i]
    assert {"breach", "divergence"} <= seen
    if autoreset == AutoresetMode.NEXT_STEP:
        assert "episode_params" in seen
    if autoreset == AutoresetMode.SAME_STEP:
        assert "final_info" in seen


def test_outputs_are_fresh_objects() -> None:
    """Nothing a step returns is overwritten by a later step."""
    env = funnelbot.ScorbotEnv()
    env.reset(seed=0)
    first = env.step(np.zeros(2, np.float32))
    kept = (first[0].copy(), {k: np.copy(v) for k, v in first[4].items()})
    for _ in range(3):
        env.step(np.ones(2, np.float32))
    np.testing.assert_array_equal(first[0], kept[0])
    for k, v in kept[1].items():
        np.testing.assert_array_equal(first[4][k], v)
    venv = funnelbot.ScorbotVecEnv(num_envs=3)
    venv.reset(seed=0)
    out = venv.step(np.zeros((3, 2), np.float32))
    kept_v = [np.copy(x) for x in out[:4]] + [{k: np.copy(v) for k, v in out[4].items()}]
    for _ in range(3):
        venv.step(np.ones((3, 2), np.float32))
    for a, b in zip(out[:4], kept_v[:4]):
        np.testing.assert_array_equal(a, b)
    for k, v in kept_v[4].items():
        np.testing.assert_array_equal(out[4][k], v)


@pytest.mark.parametrize(
    "action",
    [
        np.array([0.25, -0.5], np.float32),
        np.array([0.25, -0.5], np.float64),
        np.array([0.25, -0.5], np.float16),
        [0.25, -0.5],
        (0.25, -0.5),
        np.array([[0.25, 9.0], [-0.5, 9.0]])[:, 0],  # strided view
        np.asfortranarray(np.array([0.25, -0.5])),
    ],
)
def test_action_inputs_give_the_same_step(action) -> None:
    ref = funnelbot.ScorbotEnv()
    ref.reset(seed=3)
    expected = ref.step(np.array([0.25, -0.5], np.float64))
    env = funnelbot.ScorbotEnv()
    env.reset(seed=3)
    got = env.step(action)
    np.testing.assert_array_equal(got[0], expected[0])
    assert got[1] == expected[1]


BAD_SINGLE = [
    None, "x", {"a": 1}, 1.0, [0.0], [[0.0, 0.0]], [0.0, 0.0, 0.0], np.zeros((2, 1)), np.zeros((1, 2), np.float32),
    np.array([np.nan, 0.0], np.float32), np.array([0.0, np.inf]), [0.0, float("-inf")], np.array(["a", "b"]),
    np.array([0.0, None], dtype=object), np.array(0.5), np.zeros(0),
]


@pytest.mark.parametrize("bad", BAD_SINGLE, ids=repr)
def test_bad_single_actions_raise_value_error_and_the_env_stays_usable(bad) -> None:
    env = funnelbot.ScorbotEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)
    env.step(np.zeros(2, np.float32))


@pytest.mark.parametrize(
    "bad",
    [None, "x", np.zeros((3, 4)), np.zeros((2, 2)), np.zeros(6), np.zeros((3, 2, 1)), np.array([[0.0, np.nan]] * 3), [[0.0, 0.0]] * 2],
    ids=repr,
)
def test_bad_vector_actions_raise_value_error(bad) -> None:
    venv = funnelbot.ScorbotVecEnv(num_envs=3, threads=2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        venv.step(bad)
    venv.step(np.zeros((3, 2), np.float32))


def test_bad_actions_on_an_autoreset_step_change_nothing() -> None:
    """NEXT_STEP: a refused action on the step that would reset a done sub-env leaves the env as
    it was (the reset happens with the next valid step, with the same draws)."""
    runs, params = [], []
    for bad_first in (False, True):
        venv = funnelbot.ScorbotVecEnv(num_envs=2, max_episode_steps=2, randomize={"payload": [0.0, 1.0]})
        venv.reset(seed=5)
        venv.step(np.zeros((2, 2)))
        venv.step(np.zeros((2, 2)))  # both truncated: the next step resets them
        if bad_first:
            with pytest.raises(ValueError):
                venv.step(np.full((2, 2), np.nan))
        runs.append(venv.step(np.zeros((2, 2)))[0])
        params.append(venv.episode_params)
    np.testing.assert_array_equal(runs[0], runs[1])
    assert params[0] == params[1]


dtypes = st.sampled_from([np.float16, np.float32, np.float64, np.int8, np.int64, np.uint16, np.bool_])
shapes = st.sampled_from([(2,), (4,), (1,), (2, 1), (1, 2), (0,), ()])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(arr=st.tuples(dtypes, shapes).flatmap(lambda t: hnp.arrays(t[0], t[1])))
def test_any_array_is_accepted_or_value_error(arr: np.ndarray) -> None:
    env = funnelbot.ScorbotEnv()
    env.reset(seed=0)
    ok = arr.shape == (2,) and bool(np.all(np.isfinite(arr.astype(np.float64))))
    try:
        out = env.step(arr)
    except ValueError:
        assert not ok, f"refused a valid action {arr!r}"
        return
    assert ok, f"accepted {arr!r}"
    assert np.all(np.isfinite(out[0]))
