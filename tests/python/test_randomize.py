"""`randomize=`: the Rust tuner's uncertainty box (`Uncertainty`), drawn through the Rust box's law.

Each episode's deviation is `Uncertainty::at(u)` at u ~ U[0, 1]^d from the env's `np_random`
(`_core.box_point`), so the same `friction_scale = [0.5, 2]` means the same distribution here as
in `tune.toml`'s `[scenarios]`: log-uniform factors, not uniform ones.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import funnelbot
from funnelbot import _common, _core

#: The tuner's default box, written out from `Uncertainty::default()`'s documented values
#: (env/src/uncertainty.rs; the encoder is `DEFAULT_ENCODER`, 1.54e-4 rad/count at 200 Hz).
KNOWN_DEFAULT_BOX = {
    "payload": [0.0, 1.0],
    "friction_scale": [0.5, 2.0],
    "mass_scale": [0.8, 1.2],
    "inertia_scale": [0.8, 1.2],
    "disturbance_scale": [0.5, 2.0],
    "initial_error": 0.05,
    "encoder_resolution": 1.54e-4,
    "velocity_cutoff_hz": 200.0,
    "encoder_noise": [0.0, 1e-4],
    "reference_amplitude_scale": [0.75, 1.25],
    "reference_offset": [-0.1, 0.1],
    "reference_frequency_scale": [0.8, 1.2],
}

#: Its 18 varying dimensions in `Uncertainty::dimensions()` order (11 perturbations, the noise
#: seed, 6 of the reference).
DEFAULT_DIMENSIONS = [
    "payload",
    "friction_scale[1]", "friction_scale[2]",
    "mass_scale[1]", "mass_scale[2]",
    "inertia_scale[1]", "inertia_scale[2]",
    "disturbance_scale",
    "initial_error[1]", "initial_error[2]",
    "encoder_noise",
    "seed",
    "reference_amplitude_scale[1]", "reference_amplitude_scale[2]",
    "reference_offset[1]", "reference_offset[2]",
    "reference_frequency_scale[1]", "reference_frequency_scale[2]",
]


def box(**fields: object) -> str:
    return json.dumps(fields)


# --- (a) the Python draw is the Rust box's law ---------------------------------------------------


def test_box_point_is_the_rust_law_at_u() -> None:
    b = box(friction_scale=[0.5, 2.0], payload=[0.0, 0.3], initial_error=0.05, substeps=[1, 16])
    dims = _core.box_dimensions(b)
    assert dims == ["payload", "friction_scale[1]", "friction_scale[2]", "initial_error[1]", "initial_error[2]",
                    "seed", "substeps"]
    p = _core.box_point(b, [0.5, 0.5, 0.0, 0.25, 1.0, 0.25, 0.5])
    # Factors are log-uniform: u = 0.5 of [0.5, 2] is the geometric mean 1, not 1.25.
    assert p["friction_scale"] == [1.0, 0.5]
    assert p["payload"] == pytest.approx(0.15)  # linear
    assert p["initial_error"] == [pytest.approx(-0.025), 0.05]  # uniform in [-e, e]; u = 1 is hi exactly
    assert p["seed"] == 250_000_000  # the noise seed is a fraction of 10^9, truncated
    assert p["substeps"] == 4  # log-uniform too: the geometric mean of 1 and 16
    # Fields not given are Uncertainty::none()'s: fixed at their nominal value.
    assert p["mass_scale"] == [1.0, 1.0] and p["disturbance_scale"] == 1.0 and p["reference_offset"] == [0.0, 0.0]
    assert "encoder_noise" not in p  # encoder_resolution 0 keeps the base sensor: the option is None
    assert set(p) <= {"seed", *_common.EPISODE_OPTIONS}
    # The corners are the bounds exactly.
    lo = _core.box_point(b, [0.0] * len(dims))
    hi = _core.box_point(b, [1.0] * len(dims))
    assert lo["friction_scale"] == [0.5, 0.5] and hi["friction_scale"] == [2.0, 2.0]
    assert lo["substeps"] == 1 and hi["substeps"] == 16


def test_box_point_is_an_episode_dict_reset_accepts() -> None:
    p = _core.box_point(_common.DEFAULT_BOX_JSON, [0.3] * len(DEFAULT_DIMENSIONS))
    env = funnelbot.ScorbotEnv()
    obs, info = env.reset(seed=0, options={k: v for k, v in p.items() if k != "seed"})
    assert np.all(np.isfinite(obs))
    assert {k: v for k, v in info["episode_params"].items() if k != "seed"} == {k: v for k, v in p.items() if k != "seed"}


def test_drawn_factors_are_log_uniform() -> None:
    """Over many episodes of randomize={"friction_scale": [0.5, 2]}, ln f is uniform on
    [-ln 2, ln 2]: mean 0, sd 2 ln 2 / √12 ≈ 0.40. 2000 episodes × 2 joints (independent
    coordinates) give a standard error of 0.40 / √4000 ≈ 0.0063; the tolerance 0.03 is ~5 standard
    errors (a false failure has probability < 1e-6, and the seed is fixed anyway), while the old
    uniform draw on [0.5, 2] has E[ln f] ≈ 0.155, far outside it. The fraction below 1 tells the
    two apart as well: 1/2 log-uniform, 1/3 uniform."""
    env = funnelbot.ScorbotEnv(randomize={"friction_scale": [0.5, 2.0]})
    env.reset(seed=123)
    logs = []
    for _ in range(2000):
        _, info = env.reset()
        logs.extend(math.log(f) for f in info["episode_params"]["friction_scale"])
    x = np.array(logs)
    assert x.min() >= math.log(0.5) and x.max() <= math.log(2.0)
    assert abs(x.mean()) < 0.03, x.mean()
    assert abs(x.std() - 2 * math.log(2) / math.sqrt(12)) < 0.02, x.std()
    assert abs((x < 0).mean() - 0.5) < 0.03


# --- (b) "default" is the tuner's default box ------------------------------------------------------


def test_default_is_the_tuners_default_box() -> None:
    assert json.loads(_core.default_box_json()) == KNOWN_DEFAULT_BOX
    assert _core.box_dimensions(json.dumps(KNOWN_DEFAULT_BOX)) == DEFAULT_DIMENSIONS
    for make in (lambda: funnelbot.ScorbotEnv(randomize="default"),
                 lambda: funnelbot.ScorbotVecEnv(num_envs=2, randomize="default")):
        env = make()
        assert list(env._box.dimensions) == DEFAULT_DIMENSIONS
    env = funnelbot.ScorbotEnv(randomize="default")
    _, info = env.reset(seed=0)
    ep = info["episode_params"]
    assert -0.05 <= min(ep["initial_error"]) and max(ep["initial_error"]) <= 0.05
    assert 0.0 <= ep["encoder_noise"] <= 1e-4 and ep["encoder_resolution"] == 1.54e-4


def test_keys_not_given_are_not_randomised() -> None:
    assert funnelbot.ScorbotEnv()._box.dimensions == ("seed",)
    env = funnelbot.ScorbotEnv(randomize={"payload": [0, 0.3]})
    assert env._box.dimensions == ("payload", "seed")
    obs, info = env.reset(seed=1)
    ep = info["episode_params"]
    assert 0.0 <= ep["payload"] <= 0.3
    assert ep["friction_scale"] == [1.0, 1.0] and ep["reference_amplitude_scale"] == [1.0, 1.0]
    # Not given: the config's own initial error (the preset's [-0.05, 0.05]; F(0) = 0.2).
    assert "initial_error" not in ep and "encoder_noise" not in ep and "substeps" not in ep
    np.testing.assert_allclose(obs[:2], [-0.25, 0.25], atol=0.01)


def test_encoder_noise_alone_means_the_default_encoder() -> None:
    env = funnelbot.ScorbotEnv(randomize={"encoder_noise": [0.0, 1e-4]})
    assert env._box.dimensions == ("encoder_noise", "seed")
    _, info = env.reset(seed=2)
    assert info["episode_params"]["encoder_resolution"] == 1.54e-4
    assert 0.0 <= info["episode_params"]["encoder_noise"] <= 1e-4


def test_reset_options_are_exact_over_the_draw() -> None:
    kw = {"randomize": {"payload": [0.0, 1.0], "friction_scale": [0.5, 2.0]}}
    a, b = funnelbot.ScorbotEnv(**kw), funnelbot.ScorbotEnv(**kw)
    _, ia = a.reset(seed=4)
    _, ib = b.reset(seed=4, options={"payload": 0.7, "initial_error": [0.01, 0.0]})
    pa, pb = ia["episode_params"], ib["episode_params"]
    assert pb["payload"] == 0.7 and pb["initial_error"] == [0.01, 0.0]
    # The draw does not depend on the options: everything else is the same point.
    assert pa["seed"] == pb["seed"] and pa["friction_scale"] == pb["friction_scale"]


# --- (c) bad input names the field ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("randomize", "match"),
    [
        ({"payload": [0.3, 0.0]}, r"randomize\.payload"),
        ({"payload": [-1.0, 0.0]}, r"randomize\.payload"),
        ({"friction_scale": [0.0, 2.0]}, r"randomize\.friction_scale"),
        ({"payload": [0.0, math.nan]}, r"randomize\.payload"),
        ({"payload": "a"}, r"randomize\.payload"),
        ({"payload": [0.0, 0.1, 0.2]}, r"randomize\.payload"),
        ({"friction_scale": 1.5}, r"randomize\.friction_scale"),  # a number where the box has a pair
        ({"initial_error": [0.0, 0.1]}, r"randomize\.initial_error"),  # a pair where it has a number
        ({"initial_error": 4.0}, r"randomize\.initial_error"),
        ({"velocity_cutoff_hz": 0.0}, r"randomize\.velocity_cutoff_hz"),
        ({"substeps": [0.5, 2]}, r"randomize\.substeps"),
        ({"substeps": [0, 2]}, r"randomize\.substeps"),
        ({"payload": object()}, r"randomize\.payload"),
        ({"nope": [0, 1]}, r"nope.*payload.*friction_scale"),  # the key, and the known ones
        ({1: [0, 1]}, r"randomize"),
        ({"sensor_noise_std": [0.0, 1e-4]}, r"`encoder_noise` \(renamed; the old name is not read\)"),
        ({"sensor_noise_std": [0.0, math.nan]}, r"`encoder_noise` \(renamed"),
        ("wide", r"randomize"),
        (5, r"randomize"),
        ([("payload", (0, 1))], r"randomize"),
    ],
)
def test_bad_randomize_names_the_field(randomize: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        funnelbot.ScorbotEnv(randomize=randomize)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=match):
        funnelbot.ScorbotVecEnv(num_envs=2, randomize=randomize)  # type: ignore[arg-type]


def test_binding_errors_are_value_errors() -> None:
    b = box(payload=[0, 1])
    for args in [
        (b, [0.5]),  # one coordinate for two dimensions
        (b, [0.5, 1.5]),  # outside [0, 1]
        (b, [0.5, math.nan]),
        (b, "ab"),
        (b, None),
        (5, [0.5, 0.5]),
        ("{", [0.5, 0.5]),
        ("[1, 2]", [0.5, 0.5]),
        (box(payload=[1, 0]), [0.5, 0.5]),
    ]:
        with pytest.raises(ValueError):
            _core.box_point(*args)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"randomize\.payload"):
        _core.box_dimensions(box(payload=[1, 0]))
    with pytest.raises(ValueError, match=r"randomize\.bogus"):
        _core.box_dimensions(box(bogus=1))
    with pytest.raises(ValueError):
        _core.box_dimensions(None)  # type: ignore[arg-type]


# --- (d) a seeded env gives the same episodes twice ----------------------------------------------


def test_seeded_env_repeats_its_episodes() -> None:
    def episodes(seed: int) -> list[tuple[dict, np.ndarray]]:
        env = funnelbot.ScorbotEnv(randomize="default")
        out = [env.reset(seed=seed)]
        out += [env.reset() for _ in range(4)]
        return [(info["episode_params"], obs) for obs, info in out]

    a, b, c = episodes(9), episodes(9), episodes(10)
    for (pa, oa), (pb, ob) in zip(a, b, strict=True):
        assert pa == pb
        np.testing.assert_array_equal(oa, ob)
    assert [p for p, _ in a] != [p for p, _ in c]
    assert len({p["seed"] for p, _ in a}) == len(a), "each episode its own noise seed"


def test_vector_sub_env_i_is_the_single_env_with_seed_plus_i() -> None:
    venv = funnelbot.ScorbotVecEnv(num_envs=3, randomize="default")
    vobs, _ = venv.reset(seed=20)
    for i in range(3):
        env = funnelbot.ScorbotEnv(randomize="default")
        obs, info = env.reset(seed=20 + i)
        np.testing.assert_array_equal(vobs[i], obs)
        assert venv.episode_params[i] == info["episode_params"]
