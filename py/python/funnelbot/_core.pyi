"""Stub of the native module `funnelbot._core` (checked by `python -m mypy.stubtest funnelbot._core`)."""

import os
from typing import Any, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "ArmCore",
    "CellWorker",
    "Chain",
    "Core",
    "INFO_DIM",
    "MAX_NUM_ENVS",
    "MAX_THREADS",
    "OBS_DIM",
    "arm_box_point",
    "arm_preset_names",
    "box_dimensions",
    "box_point",
    "check_batch",
    "check_renamed_option",
    "default_box_json",
    "episode_options",
    "falsify_main",
    "lane_instructions",
    "rollout_arm_batch",
    "rollout_batch",
    "simulate",
    "simulate_arm",
    "tune_main",
]

OBS_DIM: int
INFO_DIM: int
#: The most sub-envs of one `Core` (and so of a `ScorbotVecEnv`).
MAX_NUM_ENVS: int
#: The most worker threads of `rollout_batch` and `Core` (the CLIs' `--threads` bound too).
MAX_THREADS: int

def simulate(
    preset: str | None = None,
    config_toml: str | None = None,
    config_json: str | None = None,
    overrides: list[str] = ...,
    torque_table: npt.NDArray[np.float64] | None = None,
) -> tuple[str, dict[str, npt.NDArray[np.float64]] | None, str]:
    """One rollout: (metrics JSON, trajectory dict of arrays or None, resolved config TOML)."""

def simulate_arm(
    preset: str | None = None,
    config_toml: str | None = None,
    config_json: str | None = None,
    overrides: list[str] = ...,
    log: bool = True,
) -> tuple[str, dict[str, npt.NDArray[np.float64]] | None, str]:
    """One arm rollout: (metrics JSON, trajectory dict or None, resolved config TOML). The
    trajectory holds `t` (T,) and `q`, `qd`, `e`, `bound`, `tau` of shape (T, n)."""

def arm_preset_names() -> list[str]:
    """The built-in arm loops."""

def rollout_batch(
    configs: list[tuple[str | None, str | None, str | None, list[str]]], threads: int = 0
) -> list[str]:
    """Many rollouts in parallel; one metrics JSON per config, in order."""

def rollout_arm_batch(
    configs: list[tuple[str | None, str | None, str | None, list[str]]], threads: int = 0
) -> list[str]:
    """Many arm rollouts in parallel, eight at a time on the n-joint lanes; one metrics JSON per
    config, in order."""

def lane_instructions() -> str:
    """The vector instructions the batched engine's lanes use on this CPU: "avx512", "avx2" or
    "scalar" (detected at run time; the results are the same bits on all)."""

def check_batch(configs: list[tuple[str | None, str | None, str | None, list[str]]]) -> None:
    """Check a batch as `rollout_batch` would (ValueError naming the config), without running it."""

def tune_main(argv: list[str], evaluator: Any = None) -> int:
    """The `tune` command (argv[0] is the program name), rollouts through
    `evaluator(job_id, job, cells) -> results` (local rayon when None); its exit code."""

def falsify_main(argv: list[str], evaluator: Any = None) -> int:
    """The `falsify` command, rollouts through `evaluator`; its exit code."""

@final
class CellWorker:
    """A job (JSON text from the driver) rebuilt on a node, evaluating chunks of its cells on
    `threads` threads. Pickles as (job, threads)."""

    def __new__(cls, job: str, threads: int = 1) -> CellWorker: ...
    def evaluate(self, cells: list[str]) -> list[str]:
        """The results of these cells (JSON texts), in order."""
    @property
    def threads(self) -> int: ...
    def __reduce__(self) -> tuple[Any, tuple[str, int]]: ...

#: A 1-D array-like of `n_joints` finite numbers.
_Joints = npt.ArrayLike

@final
class Chain:
    """A rigid serial chain (1 to 7 revolute joints on a fixed base) and its rigid-body dynamics,
    M(q) q̈ + C(q, q̇) q̇ + G(q) + F_f(q̇) = τ. Build it with `Chain.preset(name)`,
    `Chain.from_config(dict or TOML text)` or `Chain.from_urdf(path, tip=None)`; `model` picks the
    true chain ("actual": perturbation and payload applied) or the nominal one ("nominal").
    Arguments are 1-D arrays of n_joints floats; results are numpy arrays (M is n × n). Bad input
    raises `ValueError` naming the argument."""

    @staticmethod
    def preset(name: str, model: str = "actual") -> Chain:
        """A built-in chain: "puma560", "scorbot-2link" or "scorbot-er4u-5axis"."""
    @staticmethod
    def from_config(config: dict[str, Any] | str, model: str = "actual") -> Chain:
        """A chain from its description: a dict (the TOML schema's fields) or TOML text."""
    @staticmethod
    def from_urdf(path: str | os.PathLike[str], tip: str | None = None, model: str = "actual") -> Chain:
        """A chain from a URDF file, from its root link to `tip` (a link name) or its single leaf."""
    @staticmethod
    def preset_names() -> list[str]: ...
    def config_toml(self) -> str:
        """This chain's description as TOML text."""
    @property
    def n_joints(self) -> int: ...
    @property
    def model(self) -> str: ...
    @property
    def joint_names(self) -> list[str]: ...
    def mass_matrix(self, q: _Joints) -> npt.NDArray[np.float64]:
        """M(q), n × n (kg·m²), reflected rotor inertia included."""
    def bias(self, q: _Joints, dq: _Joints) -> npt.NDArray[np.float64]:
        """C(q, q̇) q̇ + G(q) + F_f(q̇) (N·m)."""
    def gravity(self, q: _Joints) -> npt.NDArray[np.float64]:
        """G(q) (N·m)."""
    def coriolis_times_dq(self, q: _Joints, dq: _Joints) -> npt.NDArray[np.float64]:
        """C(q, q̇) q̇ (N·m)."""
    def friction(self, dq: _Joints) -> npt.NDArray[np.float64]:
        """F_v q̇ + F_c tanh(q̇ / ε) (N·m)."""
    def inverse_dynamics(self, q: _Joints, dq: _Joints, ddq: _Joints) -> npt.NDArray[np.float64]:
        """τ = M q̈ + C q̇ + G + F_f (N·m), by RNEA."""
    def forward_dynamics(self, q: _Joints, dq: _Joints, tau: _Joints) -> npt.NDArray[np.float64]:
        """q̈ = M⁻¹ (τ − C q̇ − G − F_f) (rad/s²), by CRBA and Cholesky."""
    def energy(self, q: _Joints, dq: _Joints) -> float:
        """Kinetic plus potential energy (J)."""

def episode_options() -> list[tuple[str, str]]:
    """The episode options in draw order: (name, kind), kind in number, integer, per_joint, shared."""

def check_renamed_option(name: str) -> None:
    """Refuse a renamed episode option (the old names are not read): a `ValueError` naming its new
    name. Any other name, known or not, passes."""

def default_box_json() -> str:
    """The tuner's default uncertainty box (`Uncertainty::default()`, the `[scenarios]` default) as
    JSON text: what `randomize="default"` stands for."""

def box_dimensions(box_json: str, joints: int = 2) -> list[str]:
    """The names of the box's varying dimensions for an arm of `joints` joints (1 to 7) in
    `Uncertainty::dimensions_for(joints)` order (the coordinates of `box_point`'s and
    `arm_box_point`'s `u`), e.g. `payload`, `friction_scale[1]`, `seed`. `box_json`: a JSON
    object of `Uncertainty` fields (serde names); a field not given is `Uncertainty::none()`'s
    (not randomised). Bad input: a `ValueError` naming `randomize.<field>`."""

def box_point(box_json: str, u: list[float]) -> dict[str, Any]:
    """The deviation at the point `u` of the unit cube [0, 1]^d (`Uncertainty::at`; d =
    `len(box_dimensions(box_json))`), as an episode dict of `Core.reset`: `seed` and the episode
    options whose value is not None. u ~ U[0, 1]^d gives exactly the law of `Uncertainty::draw`."""

def arm_box_point(box_json: str, joints: int, u: list[float]) -> str:
    """The n-joint deviation at the point `u` of the unit cube (`Uncertainty::at_arm`; d =
    `len(box_dimensions(box_json, joints))`), as the JSON of an `ArmDeviation` (one value per
    joint in each per-joint field) that `ArmCore.reset` takes."""

@final
class Core:
    """`num_envs` stepped environments; batch calls run in parallel with the GIL released."""

    def __new__(
        cls,
        num_envs: int,
        mode: str,
        *,
        preset: str | None,
        config_toml: str | None,
        config_json: str | None,
        overrides: list[str],
        agent_period: float,
        episode_duration: float,
        torque_scale: tuple[float, float],
        c_bounds: tuple[tuple[float, float], tuple[float, float]] | None,
        k_bounds: tuple[tuple[float, float], tuple[float, float]] | None,
        weights: tuple[float, float, float, float],
        threads: int,
    ) -> Core:
        """No defaults: `funnelbot._common.EnvSettings` holds them and `build_core` fills them in."""
    @property
    def num_envs(self) -> int: ...
    @property
    def threads(self) -> int: ...
    def set_threads(self, threads: int) -> None: ...
    @property
    def action_dim(self) -> int: ...
    def gain_bounds(
        self,
    ) -> tuple[tuple[tuple[float, float], tuple[float, float]], tuple[tuple[float, float], tuple[float, float]]] | None: ...
    @property
    def ticks_per_step(self) -> int: ...
    @property
    def sample_period(self) -> float: ...
    @staticmethod
    def obs_names() -> list[str]: ...
    @staticmethod
    def info_names() -> list[str]: ...
    @staticmethod
    def obs_limit() -> float: ...
    def config_toml(self) -> str: ...
    def link_lengths(self) -> tuple[float, float]: ...
    def reset(
        self,
        mask: npt.NDArray[np.bool_],
        episodes: list[dict[str, object]],
        obs: npt.NDArray[np.float32],
    ) -> None: ...
    def step(
        self,
        actions: npt.ArrayLike,
        skip: npt.NDArray[np.bool_],
        obs: npt.NDArray[np.float32],
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_], npt.NDArray[np.bool_], dict[str, Any]]:
        """Step the envs where `skip` is false; (rewards, terminated, truncated, vector infos)."""
    def step_single(
        self, action: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """One step of a single env (num_envs = 1): (obs, reward, terminated, truncated, info)."""
    def info(self, i: int) -> dict[str, Any]:
        """The info dict of env `i`'s last step (single-env layout)."""
    def records(self) -> npt.NDArray[np.float64]:
        """The last step's records (num_envs × INFO_DIM, columns `info_names()`), a copy."""
    def done(self) -> list[bool]: ...
    def divergence_reason(self, i: int) -> str | None: ...

@final
class ArmCore:
    """`num_envs` sub-envs of one n-joint arm loop (`funnelbot.ArmEnv`, `ArmVecEnv`); batch calls
    run in parallel with the GIL released. Bad input raises `ValueError` naming the argument."""

    def __new__(
        cls,
        num_envs: int,
        mode: str,
        *,
        preset: str | None,
        config_toml: str | None,
        config_json: str | None,
        overrides: list[str],
        agent_period: float,
        episode_duration: float,
        torque_scale: list[float],
        c_bounds: list[tuple[float, float]] | None,
        k_bounds: list[tuple[float, float]] | None,
        weights: tuple[float, float, float, float],
        threads: int,
    ) -> ArmCore:
        """No defaults: `funnelbot.arm_env.ArmEnvSettings` holds them. `torque_scale`,
        `c_bounds`, `k_bounds`: one entry for every joint, or one per joint."""
    @property
    def num_envs(self) -> int: ...
    @property
    def n_joints(self) -> int: ...
    @property
    def threads(self) -> int: ...
    @property
    def action_dim(self) -> int:
        """2n in gains mode, n otherwise."""
    @property
    def obs_dim(self) -> int:
        """5n + 1."""
    @property
    def ticks_per_step(self) -> int: ...
    @property
    def sample_period(self) -> float: ...
    @property
    def torque_scale(self) -> list[float]: ...
    def gain_bounds(self) -> tuple[list[list[float]], list[list[float]]] | None:
        """Gains mode: ([c_lo, c_hi] per joint, [k_lo, k_hi] per joint); None otherwise."""
    def obs_names(self) -> list[str]: ...
    @staticmethod
    def obs_limit() -> float: ...
    def config_toml(self) -> str:
        """The episodes' base config as `arm.toml` text."""
    def reset(
        self,
        mask: npt.NDArray[np.bool_],
        seeds: list[int],
        obs: npt.NDArray[np.float32],
        initial_error: list[float] | None = None,
        deviations: list[str | None] | None = None,
    ) -> None:
        """Reset the sub-envs where `mask` is true with sim seed `seeds[i]` and the box point
        `deviations[i]` (`arm_box_point`'s JSON; None: the base config); writes their rows of
        `obs`."""
    def step(
        self,
        actions: npt.NDArray[np.float64],
        skip: npt.NDArray[np.bool_],
        obs: npt.NDArray[np.float32],
    ) -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.bool_], npt.NDArray[np.bool_], list[dict[str, Any] | None]
    ]:
        """Step the sub-envs where `skip` is false; (rewards, terminated, truncated, info per sub-env or None)."""
    def step_single(
        self, action: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """One step of a single env (num_envs = 1): (obs, reward, terminated, truncated, info)."""
    def info(self, i: int) -> dict[str, Any]:
        """The info dict of sub-env `i`'s last step."""
    def done(self) -> list[bool]: ...
