"""The constructor settings: each default is written once, in `EnvSettings`, and every constructor
(single env, vector env, SB3 adapter, the native core) and the docstring's Arguments table agree."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re

import gymnasium as gym
import pytest

import funnelbot
from funnelbot import _core
from funnelbot._common import DEFAULT_SETTINGS, DEFAULT_TORQUE_SCALE, EnvSettings
from funnelbot.env import ScorbotEnv
from funnelbot.vector import ScorbotVecEnv

FIELDS = {f.name: f.default for f in dataclasses.fields(EnvSettings)}


@pytest.mark.parametrize("cls", [ScorbotEnv, ScorbotVecEnv])
def test_signature_defaults_are_the_dataclass_defaults(cls: type) -> None:
    params = inspect.signature(cls.__init__).parameters
    assert set(FIELDS) <= set(params), f"{cls.__name__} lacks {sorted(set(FIELDS) - set(params))}"
    for name, default in FIELDS.items():
        assert params[name].default is default, f"{cls.__name__}({name}=...) has its own default"


@pytest.mark.parametrize("cls", [ScorbotEnv, ScorbotVecEnv])
def test_constructor_records_its_settings(cls: type) -> None:
    assert cls().settings == DEFAULT_SETTINGS
    changed = {"mode": "gains", "w_rate": 0.25, "overrides": ["sim.duration=2.0"], "threads": 2}
    assert cls(**changed).settings == dataclasses.replace(DEFAULT_SETTINGS, **changed)


def test_sb3_adapter_takes_the_dataclass_defaults() -> None:
    pytest.importorskip("stable_baselines3")
    from funnelbot.sb3 import ScorbotSB3VecEnv

    venv = ScorbotSB3VecEnv(num_envs=2)
    assert venv.venv.settings == DEFAULT_SETTINGS
    assert venv.venv.max_episode_steps == funnelbot.MAX_EPISODE_STEPS


def test_registered_time_limit_is_the_package_constant(env_id: str) -> None:
    assert gym.spec(env_id).max_episode_steps == funnelbot.MAX_EPISODE_STEPS


def test_native_core_has_no_defaults_of_its_own() -> None:
    with pytest.raises(TypeError, match="agent_period"):
        _core.Core(1, "residual")  # type: ignore[call-arg]


def _argument_rows() -> dict[str, str]:
    """Parameter → default cell of the Arguments table in `ScorbotEnv`'s docstring."""
    doc = inspect.getdoc(ScorbotEnv) or ""
    table = doc.split("## Arguments", 1)[1].split("##", 1)[0]
    rows: dict[str, str] = {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4 or cells[0] in ("parameter", "") or set(cells[0]) <= {"-"}:
            continue
        names = [n.strip() for n in cells[0].split(",")]
        defaults = [d.strip() for d in cells[2].split(",")] if len(names) > 1 else [cells[2]]
        assert len(defaults) == len(names), f"row {line!r}: one default per parameter"
        rows.update(zip(names, defaults))
    return rows


def test_docstring_arguments_table_states_the_dataclass_defaults() -> None:
    rows = _argument_rows()
    assert set(FIELDS) <= set(rows), f"Arguments table lacks {sorted(set(FIELDS) - set(rows))}"
    for name, default in FIELDS.items():
        cell = rows[name]
        if name == "torque_scale":  # None stands for the per-mode default
            stated = [float(x) for x in re.findall(r"\d+\.\d+", cell)]
            assert default is None and sorted(set(stated)) == sorted(set(DEFAULT_TORQUE_SCALE.values()))
        else:
            assert ast.literal_eval(cell) == default, f"docstring says {name} = {cell}, EnvSettings says {default!r}"
