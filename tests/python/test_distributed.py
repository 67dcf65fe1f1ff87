"""funnelbot.distributed on a real two-node Ray cluster (two raylets and object stores on the
loopback addresses 127.0.0.2 and 127.0.0.3, started and stopped by this module only), and the
evaluator seam without Ray: the same files, byte for byte, as a local run."""

from __future__ import annotations

import json
import os
import pickle
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["RAY_USAGE_STATS_ENABLED"] = "0"

import ray  # noqa: E402  (after the usage-statistics switch)
from ray.cluster_utils import Cluster  # noqa: E402

import funnelbot  # noqa: E402
from funnelbot import _core, distributed  # noqa: E402
from funnelbot.distributed import RayEvaluator  # noqa: E402

HEAD, SECOND = "127.0.0.2", "127.0.0.3"

#: A small tuning problem: 2 s runs, two perturbed scenarios of a wide reference family, λ = 8,
#: 48 evaluations, then a round of 24 on the counterexamples the first round's search finds.
TUNE_TOML = """\
set = ["sim.duration=2.0"]
[search]
budget = 48
population = 8
seed = 3
[scenarios]
count = 2
reference_amplitude_scale = [0.5, 2.0]
reference_offset = [-0.2, 0.2]
reference_frequency_scale = [0.5, 2.0]
[validation]
count = 1
substeps = 2
[benchmark]
enabled = false
[rounds]
max = 2
budget = 24
screen_budget = 40
[falsify]
budget = 60
[certify]
epsilon = 0.2
delta = 0.01
"""

FALSIFY_ARGS = ["--preset", "bench-pcc-1khz", "--set", "sim.duration=1.0", "--budget", "90", "--seed", "3"]


@pytest.fixture(scope="module")
def cluster():
    c = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 1, "node_ip_address": HEAD, "include_dashboard": False},
    )
    c.add_node(num_cpus=1, node_ip_address=SECOND)
    c.wait_for_nodes()
    ray.init(address=c.address, _node_ip_address=HEAD)
    yield c
    ray.shutdown()
    c.shutdown()


@pytest.fixture
def evaluator(cluster):
    # Its actors hold the nodes' CPUs: closed after each test, so that the next one (or a
    # command making its own evaluator) can place its actors.
    with RayEvaluator() as ev:
        yield ev


def _falsify_local(out: Path) -> bytes:
    assert _core.falsify_main(["falsify", *FALSIFY_ARGS, "--out", str(out)]) in (0, 3)
    return (out / "falsify.json").read_bytes()


@pytest.fixture(scope="module")
def local_falsification(tmp_path_factory) -> bytes:
    return _falsify_local(tmp_path_factory.mktemp("falsify-local"))


def _perturbed(n: int) -> list[dict]:
    rng = np.random.default_rng(7)
    return [
        {
            "overrides": [
                f"plant.perturbation.mass=[{rng.uniform(0.8, 1.2)}, {rng.uniform(0.8, 1.2)}]",
                f"sim.seed={k}",
            ]
        }
        for k in range(n)
    ]


def _same_table(a: funnelbot.MetricsTable, b: funnelbot.MetricsTable) -> None:
    assert a.rows == b.rows
    assert a.columns.keys() == b.columns.keys()
    for k in a.columns:
        np.testing.assert_array_equal(a.columns[k], b.columns[k])


# --- the seam without Ray ---------------------------------------------------------------------


class InProcess:
    """What a cluster does, in this process: a worker rebuilt from the job's text, uneven
    chunks evaluated last first."""

    def __init__(self, chunk: int) -> None:
        self.chunk = chunk
        self.calls: list[tuple[str, str, int]] = []
        self.cells: list[str] = []

    def __call__(self, job_id: str, job: str, cells: list[str]) -> list[str]:
        self.calls.append((job_id, job, len(cells)))
        self.cells += cells
        worker = _core.CellWorker(job, 1)
        chunks = [cells[i : i + self.chunk] for i in range(0, len(cells), self.chunk)]
        done = {k: worker.evaluate(chunks[k]) for k in reversed(range(len(chunks)))}
        return [r for k in range(len(chunks)) for r in done[k]]


def test_a_python_evaluator_writes_the_local_falsification(tmp_path, local_falsification):
    ev = InProcess(chunk=5)
    code = _core.falsify_main(["falsify", *FALSIFY_ARGS, "--out", str(tmp_path)], ev)
    assert code in (0, 3)
    assert (tmp_path / "falsify.json").read_bytes() == local_falsification
    assert sum(n for _, _, n in ev.calls) == 90
    assert len({job_id for job_id, _, _ in ev.calls}) == 1


def test_a_failing_evaluator_fails_the_command_with_its_message(tmp_path, capfd):
    def broken(job_id, job, cells):
        raise RuntimeError("node on fire")

    code = _core.falsify_main(["falsify", *FALSIFY_ARGS, "--out", str(tmp_path)], broken)
    assert code == 1
    assert "node on fire" in capfd.readouterr().err

    def short(job_id, job, cells):
        return []

    assert _core.falsify_main(["falsify", *FALSIFY_ARGS, "--out", str(tmp_path)], short) == 1
    assert "results for" in capfd.readouterr().err


def test_a_cell_worker_pickles_and_refuses_bad_input(tmp_path):
    ev = InProcess(chunk=64)
    args = [a if a != "90" else "4" for a in FALSIFY_ARGS]
    assert _core.falsify_main(["falsify", *args, "--out", str(tmp_path)], ev) in (0, 3)
    job, cells = ev.calls[0][1], ev.cells[:2]
    worker = _core.CellWorker(job, 1)
    clone = pickle.loads(pickle.dumps(worker))
    assert clone.threads == 1
    assert clone.evaluate(cells) == worker.evaluate(cells)
    with pytest.raises(ValueError, match="`job`"):
        _core.CellWorker("{}", 1)
    with pytest.raises(ValueError, match="`threads`"):
        _core.CellWorker(job, 0)
    with pytest.raises(ValueError, match="`cell`"):
        worker.evaluate(["{not json"])
    # A tuning job's cell given to a falsification's worker.
    tune_cell = json.dumps({"gains": {"kind": "paper"}, "set": "training", "index": 0})
    with pytest.raises(ValueError, match="`cell` = unknown field `gains`"):
        worker.evaluate([tune_cell])


def test_bad_arguments_are_refused_before_any_work():
    from funnelbot.distributed.__main__ import main

    for kwargs, field in [
        ({"chunk_size": 0}, "chunk_size"),
        ({"chunk_size": 2.5}, "chunk_size"),
        ({"in_flight": 0}, "in_flight"),
        ({"max_retries": -1}, "max_retries"),
        ({"cpus_per_actor": 0}, "threads"),
        ({"ready_timeout": 0}, "ready_timeout"),
        ({"stall_timeout": float("inf")}, "stall_timeout"),
        ({"in_flight": 10**6}, "in_flight"),
    ]:
        with pytest.raises(ValueError, match=field):
            RayEvaluator(**kwargs)
    with pytest.raises(ValueError, match="args"):
        distributed.tune("tune.toml", args="--budget 5")
    with pytest.raises(TypeError, match="evaluator"):
        distributed.falsify(None, None, evaluator=5)
    assert main([]) == 2
    assert main(["--help"]) == 0
    assert main(["tune", "--help"]) == 0
    for argv in (["bogus"], ["--bogus"], ["tune", "--chunk-size", "0", "--address", "127.0.0.1:1"]):
        with pytest.raises(SystemExit):
            main(argv)
    # The command's own bad input is refused before a cluster is joined (the address would hang).
    assert main(["tune", "--address", "127.0.0.1:1", "--budget", "0"]) == 2
    assert main(["falsify", "--address", "127.0.0.1:1", "--preset", "no-such-preset"]) == 2


class Interrupting(InProcess):
    """Raises KeyboardInterrupt at its `at`-th batch, as Ctrl-C inside an evaluator would."""

    def __init__(self, at: int) -> None:
        super().__init__(chunk=64)
        self.at = at

    def __call__(self, job_id: str, job: str, cells: list[str]) -> list[str]:
        if len(self.calls) + 1 == self.at:
            raise KeyboardInterrupt
        return super().__call__(job_id, job, cells)


class Signalling(InProcess):
    """Sends this process a real SIGINT at its `at`-th batch, then gives the main thread (which
    waits in Rust, checking Python's signals every 50 ms) time to see it before evaluating."""

    def __init__(self, at: int) -> None:
        super().__init__(chunk=64)
        self.at = at

    def __call__(self, job_id: str, job: str, cells: list[str]) -> list[str]:
        if len(self.calls) + 1 == self.at:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        return super().__call__(job_id, job, cells)


def _local_tune(tmp_path) -> tuple[Path, bytes]:
    config = tmp_path / "tune.toml"
    config.write_text(TUNE_TOML)
    local = tmp_path / "local"
    _core.tune_main(["tune", "--config", str(config), "--out", str(local)])
    return config, (local / "checkpoint.json").read_bytes()


def test_ctrl_c_stops_a_tune_between_batches_and_it_resumes(tmp_path):
    config, reference = _local_tune(tmp_path)
    # Ctrl-C raised by an evaluator.
    out = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt):
        _core.tune_main(["tune", "--config", str(config), "--out", str(out)], Interrupting(at=3))
    assert (out / "checkpoint.json").exists() and not (out / "result.json").exists()
    assert _core.tune_main(["tune", "--resume", str(out)]) in (0, 3)
    assert (out / "checkpoint.json").read_bytes() == reference
    # A real SIGINT to this process while the command runs (the main thread waits in Rust),
    # sent at a batch rather than after a delay, so that it cannot arrive after the run ended.
    out = tmp_path / "signalled"
    # Python's Ctrl-C handler, which a process started in the background (`cmd &` in a script)
    # lacks: such a process inherits SIGINT ignored, and Python then installs none.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            _core.tune_main(["tune", "--config", str(config), "--out", str(out)], Signalling(at=3))
    finally:
        signal.signal(signal.SIGINT, previous)
    assert (out / "checkpoint.json").exists() and not (out / "result.json").exists()
    assert _core.tune_main(["tune", "--resume", str(out)]) in (0, 3)
    assert (out / "checkpoint.json").read_bytes() == reference


def test_resuming_a_finished_run_evaluates_nothing_and_joins_no_cluster(tmp_path):
    config = tmp_path / "tune.toml"
    config.write_text(TUNE_TOML)
    out = tmp_path / "done"
    code = _core.tune_main(["tune", "--config", str(config), "--out", str(out)], InProcess(chunk=64))
    files = {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()}
    # An evaluator that fails when asked anything, and an address nothing listens on: a resume
    # that ran one rollout, or tried to join a cluster, would fail.
    never = Interrupting(at=1)
    assert _core.tune_main(["tune", "--resume", str(out)], never) == code
    assert distributed.tune(args=["--resume", str(out)], address="127.0.0.1:1") == code
    assert never.calls == []
    assert {f.name: f.read_bytes() for f in out.iterdir() if f.is_file()} == files
    # Without its report the run is not finished: the resume redoes the last step, same bytes.
    (out / "report.md").unlink()
    assert _core.tune_main(["tune", "--resume", str(out)], InProcess(chunk=64)) == code
    assert (out / "result.json").read_bytes() == files["result.json"]


# --- a real two-node cluster ------------------------------------------------------------------


def test_both_nodes_are_alive_and_used(evaluator):
    alive = [n for n in ray.nodes() if n["Alive"]]
    assert sorted(n["NodeManagerAddress"] for n in alive) == [HEAD, SECOND]
    distributed.rollout_batch(_perturbed(32), preset="bench-pcc-1khz", overrides=["sim.duration=0.2"], chunk_size=4, evaluator=evaluator)
    stats = evaluator.stats()
    assert {s["node_id"] for s in stats} == {n["NodeID"] for n in alive}
    assert all(s["cells"] > 0 for s in stats), stats


def test_distributed_rollout_batch_is_the_local_one(evaluator):
    configs = _perturbed(40)
    shared = {"preset": "bench-pcc-1khz", "overrides": ["sim.duration=0.5"]}
    local = funnelbot.rollout_batch(configs, threads=1, **shared)
    for chunk in (7, None):
        _same_table(distributed.rollout_batch(configs, chunk_size=chunk, evaluator=evaluator, **shared), local)


def test_distributed_rollout_batch_refuses_bad_input_as_the_local_one(evaluator):
    bad = [{}, {"overrides": ["sim.duration=-1"]}]
    with pytest.raises(ValueError) as local:
        funnelbot.rollout_batch(bad, preset="bench-pcc-1khz")
    with pytest.raises(ValueError) as far:
        distributed.rollout_batch(bad, preset="bench-pcc-1khz", evaluator=evaluator)
    assert str(far.value) == str(local.value)
    assert "config 1" in str(far.value) and "sim.duration" in str(far.value)
    with pytest.raises(ValueError, match="chunk_size"):
        distributed.rollout_batch(2, preset="bench-pcc-1khz", chunk_size=0, evaluator=evaluator)


def test_a_distributed_tune_writes_the_local_checkpoint(tmp_path, evaluator):
    config = tmp_path / "tune.toml"
    config.write_text(TUNE_TOML)
    local, far = tmp_path / "local", tmp_path / "far"
    code_local = _core.tune_main(["tune", "--config", str(config), "--out", str(local)])
    code_far = distributed.tune(config, far, evaluator=evaluator)
    assert code_far == code_local
    assert code_local in (0, 3), code_local
    assert all(s["cells"] > 0 for s in evaluator.stats()), "a node took no part"
    rounds = json.loads((far / "rounds.json").read_text())["state"]["rounds"]
    assert len(rounds) == 2 and rounds[0]["added"], "the first round's search found no counterexample to retune on"
    for name in ("checkpoint.json", "rounds.json", "result.json"):
        assert (far / name).exists(), name
    # A driver lost mid-run (the hidden flag stops as if killed after that checkpoint) resumes,
    # on the cluster, to the same files.
    lost = tmp_path / "lost"
    assert distributed.tune(config, lost, args=["--stop-after-generations", "3"], evaluator=evaluator) == 0
    assert not (lost / "result.json").exists()
    assert distributed.tune(None, None, args=["--resume", str(lost)], evaluator=evaluator) == code_local
    assert (lost / "checkpoint.json").read_bytes() == (local / "checkpoint.json").read_bytes()
    assert (far / "checkpoint.json").read_bytes() == (local / "checkpoint.json").read_bytes()
    # result.json and rounds.json differ only in the falsifications' wall times (and so in the
    # hash of rounds.json's content).
    for name in ("result.json", "rounds.json"):
        assert _timeless(json.loads((far / name).read_text())) == _timeless(json.loads((local / name).read_text()))


#: An n-joint tune (the tests' shared small arm problem, tests/data/tune-arm-small.toml).
ARM_TUNE_TOML = (Path(__file__).resolve().parents[1] / "data" / "tune-arm-small.toml").read_text()


def test_a_distributed_arm_tune_is_the_local_one(tmp_path, evaluator):
    config = tmp_path / "tune.toml"
    config.write_text(ARM_TUNE_TOML)
    local, far = tmp_path / "local", tmp_path / "far"
    code_local = _core.tune_main(["tune", "--config", str(config), "--out", str(local)])
    assert code_local in (0, 3), code_local
    assert distributed.tune(config, far, evaluator=evaluator) == code_local
    rounds = json.loads((far / "rounds.json").read_text())["state"]["rounds"]
    assert len(rounds) == 2 and rounds[0]["added"], "the first round's search found no counterexample to retune on"
    assert (far / "checkpoint.json").read_bytes() == (local / "checkpoint.json").read_bytes()
    for name in ("result.json", "rounds.json"):
        assert _timeless(json.loads((far / name).read_text())) == _timeless(json.loads((local / name).read_text()))


def _timeless(doc):
    if isinstance(doc, dict):
        return {k: _timeless(v) for k, v in doc.items() if k not in ("seconds", "content_hash")}
    if isinstance(doc, list):
        return [_timeless(v) for v in doc]
    return doc


def test_a_distributed_falsify_is_the_local_one(tmp_path, evaluator, local_falsification):
    assert distributed.falsify(None, tmp_path, args=FALSIFY_ARGS, evaluator=evaluator) in (0, 3)
    assert (tmp_path / "falsify.json").read_bytes() == local_falsification


#: An n-joint falsification: the PUMA 560 with a planted fast funnel (8 /s to 4 mrad), 24 points.
ARM_FALSIFY_ARGS = [
    "--arm-preset",
    "puma560-pcc",
    "--set",
    "sim.duration=0.6",
    "--set",
    "funnel.decay=[8, 8, 8, 8, 8, 8]",
    "--set",
    "funnel.rho_inf=[0.004, 0.004, 0.004, 0.004, 0.004, 0.004]",
    "--budget",
    "24",
    "--seed",
    "2",
]


def test_a_distributed_arm_falsify_is_the_local_one(tmp_path, evaluator):
    assert _core.falsify_main(["falsify", *ARM_FALSIFY_ARGS, "--out", str(tmp_path / "local")]) in (0, 3)
    local = (tmp_path / "local" / "falsify.json").read_bytes()
    code = distributed.falsify(None, tmp_path / "ray", args=ARM_FALSIFY_ARGS, evaluator=evaluator)
    assert code in (0, 3)
    assert (tmp_path / "ray" / "falsify.json").read_bytes() == local
    assert b'"mass_scale[6]"' in local


def test_a_distributed_certificate_is_the_local_one(tmp_path, evaluator):
    args = [*FALSIFY_ARGS[:4], "--certify", "--epsilon", "0.1", "--delta", "0.01", "--seed", "5"]
    assert _core.falsify_main(["falsify", *args, "--out", str(tmp_path / "local")]) in (0, 3)
    local = (tmp_path / "local" / "certificate.json").read_bytes()
    assert distributed.falsify(None, tmp_path / "ray", args=args, evaluator=evaluator) in (0, 3)
    assert (tmp_path / "ray" / "certificate.json").read_bytes() == local


def test_a_distributed_envelope_is_the_local_one(tmp_path, evaluator):
    """`falsify --envelope` on the cluster: every widened box's search on the Ray actors, the
    same `envelope.json` (edges, every step, every counterexample) as here."""
    args = [
        *FALSIFY_ARGS[:4],
        "--envelope",
        "--budget",
        "16",
        "--seed",
        "3",
        "--directions",
        "payload,whole",
        "--smallest-widening",
        "0.5",
        "--max-widening",
        "2",
        "--bisections",
        "1",
    ]
    assert _core.falsify_main(["falsify", *args, "--out", str(tmp_path / "local")]) in (0, 3)
    local = (tmp_path / "local" / "envelope.json").read_bytes()
    assert distributed.falsify(None, tmp_path / "ray", args=args, evaluator=evaluator) in (0, 3)
    assert (tmp_path / "ray" / "envelope.json").read_bytes() == local
    assert b'"direction": "whole"' in local


def test_the_command_line_runs_a_falsification_on_the_cluster(tmp_path, cluster, local_falsification):
    from funnelbot.distributed.__main__ import main

    code = main(["falsify", "--chunk-size", "8", *FALSIFY_ARGS, "--out", str(tmp_path)])
    assert code in (0, 3)
    assert (tmp_path / "falsify.json").read_bytes() == local_falsification
    assert main(["tune", "--budget", "0", "--out", str(tmp_path / "t")]) == 2


def test_a_killed_actor_is_restarted_and_the_result_is_unchanged(cluster):
    with RayEvaluator(chunk_size=4, max_retries=3) as ev:
        _kill_mid_batch(ev)


def test_a_closed_evaluator_frees_its_cpus(cluster):
    with RayEvaluator(ready_timeout=5) as first:
        with pytest.raises(RuntimeError, match="its 2 actors .2 CPUs. were not all placed"):
            RayEvaluator(ready_timeout=2)
    with pytest.raises(RuntimeError, match="closed"):
        first("id", "{}", [])
    with pytest.raises(RuntimeError, match="closed"):
        distributed.rollout_batch(3, preset="bench-pcc-1khz", chunk_size=2, evaluator=first)
    with RayEvaluator(ready_timeout=30) as again:
        assert len(again.actors) == 2


def test_a_batch_that_makes_no_progress_fails_instead_of_hanging(cluster):
    @ray.remote(num_cpus=0)
    def stuck() -> list[str]:
        time.sleep(60)
        return []

    with RayEvaluator(stall_timeout=0.5) as ev:
        started = time.monotonic()
        with pytest.raises(RuntimeError, match="no chunk finished in 0.5 s"):
            ev._map(lambda actor, chunk: stuck.remote(), ["a", "b", "c"], chunk_size=1)
        assert time.monotonic() - started < 30
        # The evaluator still works, its actors not held by the abandoned chunks.
        table = distributed.rollout_batch(2, preset="bench-pcc-1khz", overrides=["sim.duration=0.1"], evaluator=ev)
        assert len(table) == 2


def _kill_mid_batch(ev: RayEvaluator) -> None:
    before = {s["node_id"]: s["pid"] for s in ev.stats()}
    victim = ev.stats()[0]
    # About 3 s of rollouts in all, so that the kill lands mid-batch.
    configs = _perturbed(240)
    shared = {"preset": "bench-pcc-1khz", "overrides": ["sim.duration=10.0"]}
    local = funnelbot.rollout_batch(configs, threads=1, **shared)
    out: dict = {}
    run = threading.Thread(target=lambda: out.setdefault("table", distributed.rollout_batch(configs, evaluator=ev, **shared)))
    run.start()
    time.sleep(0.4)
    assert run.is_alive(), "the batch ended before the kill: make it longer"
    os.kill(victim["pid"], signal.SIGKILL)
    run.join(timeout=120)
    assert not run.is_alive()
    _same_table(out["table"], local)
    after = {s["node_id"]: s["pid"] for s in ev.stats()}
    assert after[victim["node_id"]] != before[victim["node_id"]], "the killed actor was not restarted"


def test_gymnasium_ids_work_on_workers(cluster):
    @ray.remote(num_cpus=0)
    def make(env_id: str) -> tuple[int, ...]:
        import gymnasium

        env = gymnasium.make(env_id)
        obs, _ = env.reset(seed=1)
        env.close()
        return obs.shape

    assert ray.get(make.remote("funnelbot:funnelbot/ScorbotResidual-v0")) == (24,)
