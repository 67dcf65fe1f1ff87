"""The certificate's throughput in process and on a two-node loopback Ray cluster, side by side
(not a test).

    .venv/bin/python experiments/scripts/bench_certify.py TUNED.toml BOX.toml [--repeats R]

TUNED.toml and BOX.toml: a `tune` run's `tuned.toml` and `falsification_box.toml`. Starts a real
two-node cluster on this machine (`ray.cluster_utils.Cluster`: a head on 127.0.0.2 and a second
node on 127.0.0.3, one CPU each) and stops only that cluster. Each repeat runs `falsify --certify`
(the default ε = 5e-3, δ = 1e-6: 2764 draws) once in process on two threads and once through
`funnelbot.distributed.falsify` (which starts its actors: their start-up is in the time), rows
interleaved; every cluster certificate is checked byte-identical to the in-process one. Prints
the median wall time and draws per second of each row.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

import ray  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402

from funnelbot import _core, distributed  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("tuned")
    p.add_argument("box")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    args = ["--config", a.tuned, "--uncertainty", a.box, "--certify"]
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "node_ip_address": "127.0.0.2"})
    cluster.add_node(num_cpus=1, node_ip_address="127.0.0.3")
    rows: dict[str, list[float]] = {"in process, 2 threads": [], "cluster, 2 nodes": []}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            draws = 0
            for rep in range(a.repeats):
                local, far = Path(tmp) / f"local-{rep}", Path(tmp) / f"ray-{rep}"
                t = time.perf_counter()
                code = _core.falsify_main(["falsify", *args, "--threads", "2", "--out", str(local)])
                rows["in process, 2 threads"].append(time.perf_counter() - t)
                t = time.perf_counter()
                code_far = distributed.falsify(None, far, args=args, address=cluster.address)
                rows["cluster, 2 nodes"].append(time.perf_counter() - t)
                assert code == code_far, (code, code_far)
                mine = (local / "certificate.json").read_bytes()
                assert (far / "certificate.json").read_bytes() == mine, "the cluster's certificate differs"
                draws = json.loads(mine)["draws"]
        for name, times in rows.items():
            m = statistics.median(times)
            print(f"{name}: median {m:.2f} s of {[round(x, 2) for x in times]}, {draws / m:.0f} draws/s")
    finally:
        ray.shutdown()
        cluster.shutdown()


if __name__ == "__main__":
    main()
