"""`funnelbot.Chain` against Pinocchio, an independent rigid-body library: RNEA (inverse
dynamics), CRBA (M), the nonlinear effects C q̇ + G, the generalized gravity, ABA (forward
dynamics) and the kinetic and potential energies, to 1e-9 relative, at 50 random states each, on

- PUMA 560, built here in Pinocchio from its standard DH table and inertial parameters (the
  values of the Robotics Toolbox's `mdl_puma560`, typed in again, not read from funnelbot);
- UR5 and the Panda arm (fingers removed), the same URDF file of `example-robot-data` loaded by
  both.

Friction and rotor inertia are off in both (Pinocchio models neither in these algorithms by
default), except in one test that gives Pinocchio the reflected rotor inertia as its armature.
Also: the bad-input errors of the binding (a `ValueError` naming the argument).
"""

from __future__ import annotations

import importlib.metadata
import os
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from funnelbot import Chain

# CI installs Pinocchio (the Makefile's venv packages), so there a missing one is a failure, not a skip.
if os.environ.get("CI"):
    import pinocchio as pin
else:
    pin = pytest.importorskip("pinocchio")

#: Relative tolerance against Pinocchio: both are exact algorithms in double precision; the sums
#: differ in order, so they agree to ~1e-14 of each quantity's scale, far inside this.
RTOL = 1e-9
STATES = 50

# PUMA 560, standard DH (a, alpha, d), mass, centre of mass in frame i, (Ixx, Iyy, Izz) about it,
# gear ratio and motor inertia: Corke & Armstrong-Hélouvry 1994 / Armstrong, Khatib & Burdick 1986.
PUMA = [
    (0.0, np.pi / 2, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.35, 0.0), 62.6111, 200e-6),
    (0.4318, 0.0, 0.0, 17.4, (-0.3638, 0.006, 0.2275), (0.13, 0.524, 0.539), 107.815, 200e-6),
    (0.0203, -np.pi / 2, 0.15005, 4.8, (-0.0203, -0.0141, 0.070), (0.066, 0.086, 0.0125), 53.7063, 200e-6),
    (0.0, np.pi / 2, 0.4318, 0.82, (0.0, 0.019, 0.0), (1.8e-3, 1.3e-3, 1.8e-3), 76.0364, 33e-6),
    (0.0, -np.pi / 2, 0.0, 0.34, (0.0, 0.0, 0.0), (0.3e-3, 0.4e-3, 0.3e-3), 71.923, 33e-6),
    (0.0, 0.0, 0.0, 0.09, (0.0, 0.0, 0.032), (0.15e-3, 0.15e-3, 0.04e-3), 76.686, 33e-6),
]


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def puma_pinocchio(armature: bool = False) -> Any:
    """Each joint turns about z of the previous DH frame; link i's DH frame sits at
    D_i = Tz(d) Tx(a) Rx(α) in its body frame, and so does the next joint."""
    model = pin.Model()
    parent, placement = 0, pin.SE3.Identity()
    for i, (a, alpha, d, m, r, inertia, gear, jm) in enumerate(PUMA):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i + 1}")
        dh = pin.SE3(rot_x(alpha), np.array([a, 0.0, d]))
        body = pin.Inertia(m, np.array(r), np.diag(inertia))
        model.appendBodyToJoint(jid, dh.act(body), pin.SE3.Identity())
        if armature:
            model.armature[i] = gear**2 * jm
        parent, placement = jid, dh
    model.gravity = pin.Motion(np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.0]))
    return model


def without_friction(chain: Chain, rotor: bool = False) -> Chain:
    """The same chain with its friction terms zero (and its rotor inertia reflected or not)."""
    cfg = tomllib.loads(chain.config_toml())
    cfg["reflect_rotor_inertia"] = rotor
    for link in cfg["links"]:
        link["viscous_friction"] = 0.0
        link["coulomb_friction"] = 0.0
    return Chain.from_config(cfg)


def example_urdf(name: str) -> Path:
    """A URDF file shipped by example-robot-data (found through the installed package's files)."""
    dist = importlib.metadata.distribution("example-robot-data")
    hits = [f for f in dist.files or [] if str(f).endswith(f"/{name}")]
    assert hits, f"example-robot-data ships no {name}"
    return Path(str(dist.locate_file(hits[0])))


def panda_arm(tmp_path: Path) -> Path:
    """panda.urdf without its two prismatic finger joints and their links: a 7-joint arm."""
    tree = ET.parse(example_urdf("panda.urdf"))
    robot = tree.getroot()
    fingers = [j for j in robot.findall("joint") if j.get("type") == "prismatic"]
    assert len(fingers) == 2
    for j in fingers:
        child = j.find("child").get("link")  # type: ignore[union-attr]
        robot.remove(j)
        robot.remove(next(link for link in robot.findall("link") if link.get("name") == child))
    out = tmp_path / "panda_arm.urdf"
    tree.write(out)
    return out


def symmetric(upper: np.ndarray) -> np.ndarray:
    """Pinocchio's crba fills the upper triangle."""
    return np.triu(upper) + np.triu(upper, 1).T


class Worst:
    """The largest relative error seen per quantity (relative to the quantity's largest entry
    over all states, at least 1), reported in the assertion message."""

    def __init__(self) -> None:
        self.err: dict[str, float] = {}

    def check(self, name: str, ours: np.ndarray, theirs: np.ndarray) -> None:
        ours, theirs = np.asarray(ours, dtype=float), np.asarray(theirs, dtype=float)
        assert ours.shape == theirs.shape, (name, ours.shape, theirs.shape)
        rel = float(np.max(np.abs(ours - theirs))) / max(float(np.max(np.abs(theirs))), 1.0)
        self.err[name] = max(self.err.get(name, 0.0), rel)
        assert rel <= RTOL, f"{name}: relative error {rel:.2e}\nours   {ours}\ntheirs {theirs}"


def compare(chain: Chain, model: Any, seed: int) -> dict[str, float]:
    data = model.createData()
    n = chain.n_joints
    assert model.nv == n
    rng = np.random.default_rng(seed)
    worst = Worst()
    for _ in range(STATES):
        q = rng.uniform(-np.pi, np.pi, n)
        v = rng.uniform(-2.0, 2.0, n)
        a = rng.uniform(-5.0, 5.0, n)
        tau = rng.uniform(-20.0, 20.0, n)
        worst.check("rnea", chain.inverse_dynamics(q, v, a), pin.rnea(model, data, q, v, a))
        worst.check("crba", chain.mass_matrix(q), symmetric(pin.crba(model, data, q)))
        worst.check("nonLinearEffects", chain.bias(q, v), pin.nonLinearEffects(model, data, q, v))
        g = pin.computeGeneralizedGravity(model, data, q)
        worst.check("computeGeneralizedGravity", chain.gravity(q), g)
        worst.check("coriolis", chain.coriolis_times_dq(q, v), pin.nonLinearEffects(model, data, q, v) - g)
        worst.check("aba", chain.forward_dynamics(q, v, tau), pin.aba(model, data, q, v, tau))
        energy = pin.computeKineticEnergy(model, data, q, v) + pin.computePotentialEnergy(model, data, q)
        worst.check("energy", np.array([chain.energy(q, v)]), np.array([energy]))
    return worst.err


def test_puma560_matches_pinocchio_built_from_the_dh_table() -> None:
    chain = without_friction(Chain.preset("puma560"))
    errors = compare(chain, puma_pinocchio(), seed=1)
    assert set(errors) >= {"rnea", "crba", "nonLinearEffects", "computeGeneralizedGravity", "aba"}


def test_puma560_rotor_inertia_is_pinocchios_armature() -> None:
    """The reflected rotor inertia N² J_m on M's diagonal is Pinocchio's `armature`."""
    chain = without_friction(Chain.preset("puma560"), rotor=True)
    model = puma_pinocchio(armature=True)
    data = model.createData()
    rng = np.random.default_rng(2)
    worst = Worst()
    for _ in range(STATES):
        q, v, a = rng.uniform(-np.pi, np.pi, 6), rng.uniform(-2.0, 2.0, 6), rng.uniform(-5.0, 5.0, 6)
        worst.check("crba", chain.mass_matrix(q), symmetric(pin.crba(model, data, q)))
        m = symmetric(pin.crba(model, data, q))
        worst.check("rnea", chain.inverse_dynamics(q, v, a), m @ a + pin.nonLinearEffects(model, data, q, v))


def test_ur5_urdf_matches_pinocchio_on_the_same_file() -> None:
    path = example_urdf("ur5_robot.urdf")
    chain = without_friction(Chain.from_urdf(path))
    assert chain.joint_names == [
        "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
    ]
    compare(chain, pin.buildModelFromUrdf(str(path)), seed=3)


def test_panda_arm_urdf_matches_pinocchio_on_the_same_file(tmp_path: Path) -> None:
    path = panda_arm(tmp_path)
    chain = without_friction(Chain.from_urdf(path))
    assert chain.n_joints == 7
    compare(chain, pin.buildModelFromUrdf(str(path)), seed=4)
    # The full panda.urdf is refused at its first finger, by name; a tip link picks the arm.
    with pytest.raises(ValueError, match='joint "panda_finger_joint1" type'):
        Chain.from_urdf(example_urdf("panda.urdf"))
    assert Chain.from_urdf(example_urdf("panda.urdf"), tip="panda_hand").n_joints == 7


def test_the_comparison_can_fail() -> None:
    """A 1 % heavier forearm is seen (the harness is not comparing a model with itself)."""
    cfg = tomllib.loads(without_friction(Chain.preset("puma560")).config_toml())
    cfg["links"][2]["mass"] *= 1.01
    with pytest.raises(AssertionError, match="relative error"):
        compare(Chain.from_config(cfg), puma_pinocchio(), seed=5)


# --- the binding's input checks -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda c: c.mass_matrix(np.zeros(5)), r"invalid `q` = 5 values: expected a 1-D array of 6"),
        (lambda c: c.mass_matrix(np.zeros((2, 3))), r"invalid `q` = an array of shape \[2, 3\]"),
        (lambda c: c.gravity("abc"), r"invalid `q` = 'abc'"),
        (lambda c: c.bias(np.zeros(6), [0, 0, np.nan, 0, 0, 0]), r"invalid `dq\[2\]` = NaN"),
        (lambda c: c.coriolis_times_dq(np.zeros(6), np.zeros(7)), r"invalid `dq` = 7 values"),
        (lambda c: c.inverse_dynamics(np.zeros(6), np.zeros(6), [1, 2]), r"invalid `ddq` = 2 values"),
        (lambda c: c.forward_dynamics(np.zeros(6), np.zeros(6), [np.inf] * 6), r"invalid `tau\[0\]` = inf"),
        (lambda c: c.energy(np.zeros(6), None), r"invalid `dq` = None"),
        (lambda c: c.friction([[0.0] * 6]), r"invalid `dq` = \[\[0.0, 0.0"),
        (lambda c: c.friction(np.zeros((1, 6), dtype=np.float32)), r"invalid `dq` = an array of shape \[1, 6\]"),
    ],
)
def test_bad_arrays_are_value_errors_naming_the_argument(call: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call(Chain.preset("puma560"))


def test_bad_constructors_are_value_errors() -> None:
    with pytest.raises(ValueError, match="unknown chain preset `puma`; known: puma560"):
        Chain.preset("puma")
    with pytest.raises(ValueError, match='invalid `model` = "truth"'):
        Chain.preset("puma560", model="truth")
    cfg = tomllib.loads(Chain.preset("scorbot-2link").config_toml())
    cfg["links"][1]["mass"] = -1.0
    with pytest.raises(ValueError, match=r"invalid `links\[2\].mass` = -1"):
        Chain.from_config(cfg)
    cfg["links"][1]["massive"] = 1.0
    with pytest.raises(ValueError, match="unknown field `massive`"):
        Chain.from_config(cfg)
    cfg = tomllib.loads(Chain.preset("scorbot-2link").config_toml())
    cfg["links"] = cfg["links"] * 4
    with pytest.raises(ValueError, match=r"invalid `links` = 8 links: expected 1..=7"):
        Chain.from_config(cfg)
    cfg["links"] = []
    with pytest.raises(ValueError, match=r"invalid `links` = 0 links"):
        Chain.from_config(cfg)
    with pytest.raises(ValueError, match="expected a dict or TOML text"):
        Chain.from_config(3)
    with pytest.raises(ValueError, match="cannot read URDF file"):
        Chain.from_urdf("/nonexistent/arm.urdf")


def test_presets_names_models_and_round_trip() -> None:
    assert Chain.preset_names() == ["puma560", "scorbot-2link", "scorbot-er4u-5axis"]
    for name in Chain.preset_names():
        c = Chain.preset(name)
        back = Chain.from_config(c.config_toml())
        q = np.linspace(-1.0, 1.0, c.n_joints)
        np.testing.assert_array_equal(back.mass_matrix(q), c.mass_matrix(q))
    assert Chain.preset("puma560", model="nominal").model == "nominal"
    assert repr(Chain.preset("puma560")) == "Chain(puma560, n_joints=6, model=actual)"
