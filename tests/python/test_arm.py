"""`funnelbot.simulate_arm`: the n-joint closed loop from Python. The PUMA 560 preset tracks
inside its funnel; the trajectory's arrays are (T, n); a dict, a file and overrides layer as
for `simulate`; the log does not change the run; the GIL is released; bad input is a
`ValueError` naming the field; the metrics are the CLI's (`simulate --arm-preset`); a URDF arm
runs through its `[chain]` table; a batch (`rollout_arm_batch`) is each config run alone."""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import threading
import tomllib
from pathlib import Path

import numpy as np
import pytest

import funnelbot

PUMA = "puma560-pcc"
SHORT = ["sim.duration=0.3"]


def test_the_puma_preset_tracks_inside_its_funnel_on_all_six_joints() -> None:
    r = funnelbot.simulate_arm(PUMA)
    m = r.metrics
    assert m["completed"] and m["breach"] is None and m["divergence"] is None, m
    assert m["duration"] == 10.0
    assert len(m["rms_torque"]) == 6 and all(x > 0.0 for x in m["rms_torque"])
    assert all(0.0 < x < 1.0 for x in m["min_margin"]), m["min_margin"]
    tr = r.trajectory
    assert tr is not None
    # Logged every controller period (1 ms) when sim.log_period is not set, both ends included.
    assert tr["t"].shape == (10_001,)
    for name in ("q", "qd", "e", "bound", "tau"):
        assert tr[name].shape == (10_001, 6), name
        assert tr[name].dtype == np.float64
    np.testing.assert_array_equal(tr["e"], tr["q"] - tr["qd"])
    assert np.all(np.diff(tr["t"]) > 0)
    assert np.all(np.abs(tr["e"]) < tr["bound"])


def test_the_five_axis_preset_has_five_columns() -> None:
    assert funnelbot.arm_preset_names() == ["puma560-pcc", "scorbot-er4u-5axis-pcc"]
    tr = funnelbot.simulate_arm("scorbot-er4u-5axis-pcc", overrides=SHORT).trajectory
    assert tr is not None and tr["tau"].shape == (301, 5)


def test_a_dict_config_over_the_preset_changes_the_run() -> None:
    base = funnelbot.simulate_arm(PUMA, overrides=SHORT, log=False).metrics
    stiffer = funnelbot.simulate_arm(PUMA, config={"controller": {"k": [80.0] * 6}}, overrides=SHORT, log=False)
    for j in range(6):
        assert stiffer.metrics["rms_torque"][j] != base["rms_torque"][j], j
    assert "k = [80.0, 80.0, 80.0, 80.0, 80.0, 80.0]" in stiffer.config_toml
    # One joint's gain by index: the grammar of `--set`.
    one = funnelbot.simulate_arm(PUMA, overrides=[*SHORT, "controller.k[2]=80"], log=False)
    assert "k = [50.0, 80.0, 50.0, 50.0, 50.0, 50.0]" in one.config_toml
    assert one.metrics["rms_torque"][1] != base["rms_torque"][1]


def test_the_resolved_config_a_file_and_a_dict_rerun_the_same_run(tmp_path: Path) -> None:
    r = funnelbot.simulate_arm(PUMA, overrides=SHORT, log=False)
    path = tmp_path / "arm.toml"
    path.write_text(r.config_toml)
    assert funnelbot.simulate_arm(config=path, log=False).metrics == r.metrics
    assert funnelbot.simulate_arm(config=str(path), log=False).metrics == r.metrics
    assert funnelbot.simulate_arm(config=tomllib.loads(r.config_toml), log=False).metrics == r.metrics


def test_logging_does_not_change_the_run() -> None:
    logged = funnelbot.simulate_arm(PUMA, overrides=SHORT)
    bare = funnelbot.simulate_arm(PUMA, overrides=SHORT, log=False)
    assert bare.trajectory is None and logged.trajectory is not None
    assert logged.metrics == bare.metrics
    coarse = funnelbot.simulate_arm(PUMA, overrides=[*SHORT, "sim.log_period=0.01"]).trajectory
    assert coarse is not None and coarse["t"].shape == (31,)


def test_the_run_releases_the_gil() -> None:
    # With the GIL held for the whole rollout this thread could not count at all meanwhile.
    done = threading.Event()
    count = 0

    def run() -> None:
        funnelbot.simulate_arm(PUMA, overrides=["sim.duration=2"], log=False)
        done.set()

    worker = threading.Thread(target=run)
    worker.start()
    while not done.is_set():
        count += 1
    worker.join()
    assert count > 1000, count


@pytest.mark.parametrize(
    ("kwargs", "needles"),
    [
        ({"preset": "nope"}, ["unknown arm preset `nope`", PUMA]),
        ({"preset": PUMA, "overrides": ["controller.k=[1, 2, 3, 4, 5, 6, 7]"]}, ["`controller.k`", "expected 6"]),
        ({"preset": PUMA, "config": {"funnel": {"rho0": [0.2] * 5}}}, ["`funnel.rho0`", "expected 6"]),
        ({"preset": PUMA, "overrides": ["controller.k[7]=1"]}, ["controller.k[7]", "1..=6"]),
        ({"preset": PUMA, "config": {"controller": {"bogus": 1}}}, ["unknown field `bogus`"]),
        ({"preset": PUMA, "overrides": ["bogus=1"]}, ["unknown field `bogus`"]),
        ({"preset": PUMA, "overrides": ["sim.duration=-1"]}, ["`sim.duration` = -1"]),
        ({"preset": PUMA, "overrides": ["initial.error[2]=0.5"]}, ["joint 2", "outside its funnel"]),
        ({"preset": PUMA, "config": 5}, ["`config`"]),
        ({"preset": PUMA, "overrides": "sim.duration=1"}, ["`overrides`"]),
        ({"preset": PUMA, "log": "yes"}, ["`log`"]),
        ({}, ["`preset`", "`config`"]),
    ],
)
def test_bad_input_is_a_value_error_naming_the_field(kwargs, needles) -> None:
    with pytest.raises(ValueError) as e:
        funnelbot.simulate_arm(**kwargs)
    for needle in needles:
        assert needle in str(e.value), (needle, str(e.value))


def test_a_missing_config_file_is_an_error_naming_it(tmp_path: Path) -> None:
    with pytest.raises(OSError, match="nope.toml"):
        funnelbot.simulate_arm(config=tmp_path / "nope.toml")


def test_a_urdf_arm_runs_through_its_chain_table() -> None:
    # arm.toml does not read a URDF file itself; its chain table, from `Chain.from_urdf`, does.
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        if os.environ.get("CI"):
            raise
        pytest.skip("example-robot-data is not installed (the Makefile's venv has it)")
    hits = [f for f in dist.files or [] if str(f).endswith("/ur5_robot.urdf")]
    assert hits, "example-robot-data ships no ur5_robot.urdf"
    chain = funnelbot.Chain.from_urdf(str(dist.locate_file(hits[0])))
    cfg = tomllib.loads(funnelbot.simulate_arm(PUMA, log=False).config_toml)
    del cfg["arm"]
    cfg["chain"] = tomllib.loads(chain.config_toml())
    r = funnelbot.simulate_arm(config=cfg, overrides=SHORT)
    assert r.metrics["completed"] and r.metrics["breach"] is None, r.metrics
    assert r.trajectory is not None and r.trajectory["q"].shape == (301, 6)


def test_metrics_equal_the_cli() -> None:
    # `make test-py` builds the CLI from the same sources and names it (see test_core.py).
    exe = os.environ.get("FUNNELBOT_SIMULATE")
    if exe is None:
        pytest.skip("set FUNNELBOT_SIMULATE to a simulate binary built from this checkout (make test-py does)")
    args = ["--arm-preset", PUMA, "--set", "sim.duration=0.2", "--set", "controller.k[3]=70"]
    cli = json.loads(subprocess.run([str(exe), *args], check=True, capture_output=True, text=True).stdout)
    py = funnelbot.simulate_arm(PUMA, overrides=["sim.duration=0.2", "controller.k[3]=70"]).metrics
    assert list(py) == list(cli)
    assert py == cli


def test_a_batch_of_arms_is_each_run_alone_at_any_thread_count() -> None:
    """`rollout_arm_batch`: the n-joint lanes give each config `simulate_arm`'s metrics, bit for
    bit, in input order at any thread count; the table has one column per joint."""
    items = [
        {"overrides": [f"initial.error[1]={0.01 * (1 + i % 4)}", "sim.substeps=4"]} for i in range(11)
    ] + [{"preset": "scorbot-er4u-5axis-pcc", "overrides": ["sim.duration=0.15"]}]
    alone = [
        funnelbot.simulate_arm(it.get("preset", PUMA), overrides=[*SHORT, *it["overrides"]], log=False).metrics
        for it in items
    ]
    for threads in (1, 2):
        table = funnelbot.rollout_arm_batch(items, preset=PUMA, overrides=SHORT, threads=threads)
        assert table.rows == alone, threads
    # One column per joint of the longest arm; the 5-joint row has none for joint 6.
    assert table.columns["rms_torque_6"].shape == (12,)
    assert np.isnan(table.columns["rms_torque_6"][-1]) and not np.isnan(table.columns["rms_torque_6"][:-1]).any()
    np.testing.assert_array_equal(table.columns["rms_torque_2"], [m["rms_torque"][1] for m in alone])
    assert not table.columns["joint_limit_hit"].any()


def test_a_bad_config_in_an_arm_batch_is_named_by_its_place() -> None:
    with pytest.raises(ValueError, match=r"config 1: .*controller\.k"):
        funnelbot.rollout_arm_batch([{}, {"overrides": ["controller.k=[1.0, 2.0]"]}], preset=PUMA)
