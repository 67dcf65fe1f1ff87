"""funnelbot on a Ray cluster: rollouts, tuning and worst-case searches past one machine.

Ray moves evaluation only. CMA-ES, checkpoints, counterexample rounds, reports and validation stay
in the Rust driver (the same `tune` and `falsify` commands, flags, files and exit codes); each
batch of rollouts (*cells*: a candidate on a scenario, a point of an uncertainty box) is split into
chunks evaluated by one actor per node, each running the same Rust rollout code on its node's
cores. A cell's result depends only on its job and the cell, so results are gathered in order and
a cluster run writes the same `checkpoint.json` and `falsify.json`, byte for byte, as a local run
with the same seed; a lost actor is restarted and its chunks retried without changing a bit, and a
lost driver is `--resume`d.

- `rollout_batch(configs, ...)`: `funnelbot.rollout_batch` across the cluster (same results).
- `tune(config, out, ...)`, `falsify(config, out, ...)`: the commands with a cluster's evaluator;
  also `python -m funnelbot.distributed tune --config tune.toml --address auto`.
- `RayEvaluator`: the evaluator itself (one actor per node, about four chunks per actor and batch,
  each at least the actor's thread count, two chunks in flight per actor, an explicit rayon
  thread count per actor).

Ray is imported when first needed (`pip install funnelbot[ray]`). Usage statistics are off unless
`RAY_USAGE_STATS_ENABLED` is set.
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict, deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from funnelbot import _core
from funnelbot import _batch_items
from funnelbot import _metrics_table
from funnelbot._common import check_threads

__all__ = ["RayEvaluator", "check_settings", "connect", "falsify", "rollout_batch", "tune"]

#: The smallest chunk: a task costs an actor about 2.5 ms beyond its rollouts, a 10 s rollout at
#: 1 kHz about 6.3 ms on one core (experiments/scripts/bench_ray.py); from 16 rollouts a task the cluster
#: ran at 90 % of the same cores in one process.
MIN_CHUNK = 16
#: Jobs (tuning rounds, falsifications) an actor keeps built.
_KEPT_JOBS = 4


def _ray() -> Any:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError("funnelbot.distributed needs Ray: pip install 'funnelbot[ray]' (or ray)") from e
    return ray


def connect(address: str | None = None, **init_kwargs: Any) -> None:
    """Join a cluster (`address`: `"auto"`, `"ray://host:10001"`, `"host:6379"`; None: the
    cluster of `RAY_ADDRESS`, or a new local one), unless this process is already connected."""
    ray = _ray()
    if not ray.is_initialized():
        ray.init(address=address, **init_kwargs)


class _NodeWorker:
    """One per node: keeps the jobs it was sent built (`CellWorker`) and evaluates chunks of their
    cells on `threads` rayon threads (Ray sets OMP_NUM_THREADS for an actor, not rayon's count)."""

    def __init__(self, threads: int) -> None:
        self.threads = threads
        self.jobs: OrderedDict[str, _core.CellWorker] = OrderedDict()
        self.cells = 0

    def evaluate(self, job_id: str, job: str, cells: list[str]) -> list[str]:
        worker = self.jobs.get(job_id)
        if worker is None:
            worker = self.jobs[job_id] = _core.CellWorker(job, self.threads)
            while len(self.jobs) > _KEPT_JOBS:
                self.jobs.popitem(last=False)
        self.jobs.move_to_end(job_id)
        out = worker.evaluate(cells)
        self.cells += len(cells)
        return out

    def rollout_batch(self, batch: list[tuple[str | None, str | None, str | None, list[str]]]) -> list[str]:
        out = _core.rollout_batch(batch, self.threads)
        self.cells += len(batch)
        return out

    def info(self) -> dict[str, Any]:
        import ray

        return {"node_id": ray.get_runtime_context().get_node_id(), "pid": os.getpid(), "cells": self.cells}


class RayEvaluator:
    """Evaluates batches of cells on the connected Ray cluster.

    One actor per alive node (pinned there, softly, so a restart may move it), reserving
    `cpus_per_actor` CPUs (default: all of the node's) and running that many rayon threads. A
    batch of N cells is cut into chunks of `chunk_size` (default max(16, T, ⌈N / (4 · actors)⌉),
    T the largest actor's thread count: about four chunks per actor, each big enough for its
    threads), and each actor keeps `in_flight` chunks queued so it never waits for a round trip.
    An actor whose process dies is restarted up to `max_retries` times and its chunks retried:
    the work is seeded and idempotent, so a retry cannot change a result. A batch in which no
    chunk finishes for `stall_timeout` seconds (a lost node whose actor finds no free CPUs
    elsewhere) fails the command, which then resumes with `--resume`. Call it as the tuner does:
    `evaluator(job_id, job, cells)`.

    The actors hold their CPUs until `close()` (or the end of a `with` block, or of the driver).
    """

    def __init__(
        self,
        *,
        chunk_size: int | None = None,
        in_flight: int = 2,
        cpus_per_actor: int | None = None,
        max_retries: int = 3,
        ready_timeout: float = 60.0,
        stall_timeout: float = 600.0,
    ) -> None:
        check_settings(chunk_size, in_flight, cpus_per_actor, max_retries, ready_timeout, stall_timeout)
        ray = _ray()
        if not ray.is_initialized():
            raise RuntimeError("RayEvaluator: not connected to a cluster; call funnelbot.distributed.connect() first")
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        self.chunk_size = chunk_size
        self.in_flight = in_flight
        self.stall_timeout = stall_timeout
        actor = ray.remote(_NodeWorker)
        self._actors = []
        self._cpus = 0
        self._threads = 0
        self._job: tuple[str, Any] | None = None
        try:
            self._start(ray, actor, cpus_per_actor, max_retries, ready_timeout, NodeAffinitySchedulingStrategy)
        except BaseException:
            # Whatever stopped the start (a node without funnelbot, a timeout, Ctrl-C): the
            # actors already placed must not keep their CPUs.
            self.close()
            raise

    def _start(
        self, ray: Any, actor: Any, cpus_per_actor: int | None, max_retries: int, ready_timeout: float, affinity: Any
    ) -> None:
        for node in ray.nodes():
            cpus = int(node.get("Resources", {}).get("CPU", 0))
            if not node.get("Alive") or cpus < 1:
                continue
            threads = min(cpus_per_actor or cpus, cpus)
            self._actors.append(
                actor.options(
                    num_cpus=threads,
                    max_restarts=max_retries,
                    max_task_retries=max_retries,
                    scheduling_strategy=affinity(node_id=node["NodeID"], soft=True),
                ).remote(threads)
            )
            self._cpus += threads
            self._threads = max(self._threads, threads)
        if not self._actors:
            raise RuntimeError("RayEvaluator: the cluster has no alive node with a CPU (or it was closed)")
        # Each actor holds its node's CPUs: wait until all are placed, rather than hang on the
        # first batch when the CPUs are held elsewhere (another evaluator not closed).
        try:
            ray.get([a.info.remote() for a in self._actors], timeout=ready_timeout)
        except ray.exceptions.GetTimeoutError:
            raise RuntimeError(
                f"RayEvaluator: its {len(self._actors)} actors ({self._cpus} CPUs) were not all placed within "
                f"{ready_timeout} s; are the nodes' CPUs held by another RayEvaluator (close() it) or by other work?"
            ) from None

    def close(self) -> None:
        """Stop the actors (their CPUs are free again). The evaluator cannot be used after."""
        ray = _ray()
        for a in self._actors:
            ray.kill(a)
        self._actors = []
        self._cpus = 0

    def __enter__(self) -> RayEvaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def actors(self) -> list[Any]:
        """The actor handles, one per node."""
        return list(self._actors)

    def chunk_for(self, n: int) -> int:
        """The chunk size of a batch of `n` cells: about four chunks per actor, at least
        `MIN_CHUNK` cells (the round trip) and at least the largest actor's thread count (an actor
        evaluates one chunk at a time, on all its threads)."""
        return self.chunk_size or max(MIN_CHUNK, self._threads, math.ceil(n / (4 * max(len(self._actors), 1))))

    def stats(self) -> list[dict[str, Any]]:
        """Per actor: its node id, process id and the cells it has evaluated (since its last start)."""
        ray = _ray()
        return ray.get([a.info.remote() for a in self._actors])

    def __call__(self, job_id: str, job: str, cells: list[str]) -> list[str]:
        ray = _ray()
        if self._job is None or self._job[0] != job_id:
            self._job = (job_id, ray.put(job))
        job_ref = self._job[1]
        return self._map(lambda actor, chunk: actor.evaluate.remote(job_id, job_ref, chunk), cells)

    def _map(self, submit: Any, items: Sequence[Any], chunk_size: int | None = None) -> list[Any]:
        """Chunks of `items` through the actors, `in_flight` queued per actor; results in order."""
        if not self._actors:
            raise RuntimeError("RayEvaluator: closed")
        ray = _ray()
        size = chunk_size or self.chunk_for(len(items))
        queue = deque((k, list(items[i : i + size])) for k, i in enumerate(range(0, len(items), size)))
        results: list[list[Any] | None] = [None] * len(queue)
        pending: dict[Any, tuple[int, int]] = {}

        def feed(a: int) -> None:
            if queue:
                k, chunk = queue.popleft()
                pending[submit(self._actors[a], chunk)] = (k, a)

        for _ in range(self.in_flight):
            for a in range(len(self._actors)):
                feed(a)
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1, timeout=self.stall_timeout)
                if not done:
                    # An actor that cannot be restarted anywhere (its node lost, every other
                    # node's CPUs held) would otherwise be waited for forever.
                    raise RuntimeError(
                        f"RayEvaluator: no chunk finished in {self.stall_timeout} s "
                        f"({len(pending)} pending); a lost node whose actor cannot be placed again?"
                    )
                for ref in done:
                    k, a = pending.pop(ref)
                    results[k] = ray.get(ref)
                    feed(a)
        finally:
            # On an error the other chunks are abandoned: do not let them hold the actors.
            for ref in pending:
                ray.cancel(ref)
        return [r for chunk in results if chunk is not None for r in chunk]


class _OnFirstBatch:
    """A `RayEvaluator` made at the first batch: a command refuses bad input, prints its help or
    resumes a finished run without joining a cluster or starting actors."""

    def __init__(self, address: str | None, settings: dict[str, Any]) -> None:
        check_settings(**settings)
        self.address, self.settings = address, settings
        self.evaluator: RayEvaluator | None = None

    def __call__(self, job_id: str, job: str, cells: list[str]) -> list[str]:
        if self.evaluator is None:
            connect(self.address)
            self.evaluator = RayEvaluator(**self.settings)
        return self.evaluator(job_id, job, cells)

    def close(self) -> None:
        if self.evaluator is not None:
            self.evaluator.close()


def _with_evaluator(evaluator: Any, address: str | None, run: Any, settings: dict[str, Any] | None = None) -> Any:
    """`run(evaluator)` with the given evaluator, or with one made at the first batch and closed
    after the call."""
    if evaluator is not None:
        if not callable(evaluator):
            raise TypeError(f"invalid `evaluator` = {evaluator!r}: expected a RayEvaluator or a callable (job_id, job, cells) -> results")
        return run(evaluator)
    lazy = _OnFirstBatch(address, settings or {})
    try:
        return run(lazy)
    finally:
        lazy.close()


def check_settings(
    chunk_size: int | None = None,
    in_flight: int = 2,
    cpus_per_actor: int | None = None,
    max_retries: int = 3,
    ready_timeout: float = 60.0,
    stall_timeout: float = 600.0,
) -> None:
    """Refuse a `RayEvaluator` setting outside its range (a ValueError naming it)."""

    def whole(x: Any) -> bool:
        return isinstance(x, int) and not isinstance(x, bool)

    if chunk_size is not None and not (whole(chunk_size) and chunk_size >= 1):
        raise ValueError(f"invalid `chunk_size` = {chunk_size!r}: expected a positive integer or None")
    if not (whole(in_flight) and 1 <= in_flight <= 1000):
        raise ValueError(f"invalid `in_flight` = {in_flight!r}: expected an integer in 1..=1000")
    if not (whole(max_retries) and 0 <= max_retries <= 1000):
        raise ValueError(f"invalid `max_retries` = {max_retries!r}: expected an integer in 0..=1000")
    if cpus_per_actor is not None:
        check_threads(cpus_per_actor)
    for name, value in (("ready_timeout", ready_timeout), ("stall_timeout", stall_timeout)):
        seconds = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (seconds and 0 < value <= 86400):
            raise ValueError(f"invalid `{name}` = {value!r}: expected seconds in (0, 86400]")


def rollout_batch(
    configs: Sequence[Mapping[str, Any]] | int,
    *,
    preset: str | None = None,
    config: Mapping[str, Any] | str | Path | None = None,
    overrides: Sequence[str] = (),
    chunk_size: int | None = None,
    address: str | None = None,
    evaluator: RayEvaluator | None = None,
) -> Any:
    """`funnelbot.rollout_batch` on the cluster: the same arguments, the same `MetricsTable`, bit
    for bit. The batch is checked on the driver first (the same `ValueError` naming the config);
    `chunk_size` overrides the evaluator's chunking."""
    batch = _batch_items(configs, preset=preset, config=config, overrides=overrides)
    _core.check_batch(batch)
    check_settings(chunk_size=chunk_size)

    def run(ev: RayEvaluator) -> list[str]:
        return ev._map(lambda actor, chunk: actor.rollout_batch.remote(chunk), batch, chunk_size)

    if evaluator is not None:
        return _metrics_table(run(evaluator))
    connect(address)
    with RayEvaluator() as ev:
        return _metrics_table(run(ev))


def command_entry(program: str) -> Any:
    """`_core.tune_main` or `_core.falsify_main`; a clear error when this build of the module was
    made without the commands (`maturin develop --no-default-features`)."""
    run = getattr(_core, f"{program}_main", None)
    if run is None:
        raise RuntimeError(
            f"this build of funnelbot._core has no `{program}` command: it was built without the Rust "
            "feature `commands` (rebuild with the default features, e.g. `maturin develop -m py/Cargo.toml`)"
        )
    return run


def _command(
    program: str,
    config: str | Path | None,
    out: str | Path | None,
    args: Sequence[str],
    address: str | None,
    evaluator: RayEvaluator | None,
) -> int:
    """`program --config CONFIG --out OUT ARGS...` through its `_core.*_main` on the cluster."""
    run = command_entry(program)
    if isinstance(args, (str, bytes)):
        raise ValueError("invalid `args`: expected a list of command-line arguments, not one string")
    argv = [program]
    if config is not None:
        argv += ["--config", str(config)]
    if out is not None:
        argv += ["--out", str(out)]
    argv += [os.fspath(a) if isinstance(a, os.PathLike) else str(a) for a in args]
    return int(_with_evaluator(evaluator, address, lambda ev: run(argv, ev)))


def tune(
    config: str | Path | None = None,
    out: str | Path | None = None,
    *,
    args: Sequence[str] = (),
    address: str | None = None,
    evaluator: RayEvaluator | None = None,
) -> int:
    """Run `tune --config CONFIG --out OUT ARGS...` with every rollout on the cluster; returns
    tune's exit code (0 feasible and robust, 1 no feasible point, 2 bad input, 3 counterexamples
    remain). `args` are tune's own flags (`["--resume", "out/tune"]`, `["--budget", "600"]`)."""
    return _command("tune", config, out, args, address, evaluator)


def falsify(
    config: str | Path | None = None,
    out: str | Path | None = None,
    *,
    args: Sequence[str] = (),
    address: str | None = None,
    evaluator: RayEvaluator | None = None,
) -> int:
    """Run `falsify --config CONFIG --out OUT ARGS...` (`--uncertainty`, `--budget`, `--seed`,
    ...; `config=None` with `--arm FILE` or `--arm-preset NAME` in ARGS for an n-joint arm) with
    every rollout on the cluster; returns falsify's exit code (0 none found, 3 found, 2 bad
    input)."""
    return _command("falsify", config, out, args, address, evaluator)
