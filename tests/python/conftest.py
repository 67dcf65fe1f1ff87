"""Shared fixtures of the Python suite: short episodes keep the whole suite well under a minute."""

from __future__ import annotations

import numpy as np
import pytest

import funnelbot  # noqa: F401  (registers the IDs)

IDS = list(funnelbot.ENV_IDS)

#: A funnel wide enough that open-loop torques do not breach it within a test.
WIDE = ["funnel.rho0=[3.0, 3.0]", "funnel.rho_inf=[3.0, 3.0]"]


@pytest.fixture(params=IDS)
def env_id(request: pytest.FixtureRequest) -> str:
    return request.param


def rollout(env, seed: int, actions: np.ndarray):
    """(observations, rewards, terminated, truncated) of a rollout with fixed actions (each row
    cut to the env's action dimension: 4 in gains mode, 2 otherwise)."""
    dim = env.action_space.shape[0]
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards, terms, truncs = [], [], []
    for a in actions:
        obs, r, te, tr, _ = env.step(a[:dim])
        out.append(obs)
        rewards.append(r)
        terms.append(te)
        truncs.append(tr)
        if te or tr:
            break
    return np.array(out), np.array(rewards), np.array(terms), np.array(truncs)


@pytest.fixture
def train_module(monkeypatch: pytest.MonkeyPatch):
    """`experiments/scripts/train` on sys.path as package `experiments_train` (the script is not installed)."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "experiments" / "scripts" / "train" / "train.py"
    spec = importlib.util.spec_from_file_location("experiments_train.train", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    pkg = type(sys)("experiments_train")
    pkg.train = mod  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "experiments_train", pkg)
    monkeypatch.setitem(sys.modules, "experiments_train.train", mod)
    spec.loader.exec_module(mod)
    return mod
