"""`python -m funnelbot.distributed {tune,falsify} [--address A] [--chunk-size N] [ARGS...]`.

ARGS are the command's own flags, exactly as the `tune` and `falsify` binaries take them
(`--config tune.toml`, `--resume out/tune`, `--budget 600`, `--help`); only where the rollouts
run changes. The exit code is the command's (130 after Ctrl-C, which stops the command between
two batches: a tune continues from its last checkpoint with `--resume DIR`).
"""

from __future__ import annotations

import argparse
import sys

from funnelbot.distributed import _with_evaluator, check_settings, command_entry


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m funnelbot.distributed",
        description="Run funnelbot's tune or falsify with every rollout on a Ray cluster.",
        epilog="Every other argument goes to the command: `python -m funnelbot.distributed tune --help` lists them.",
        add_help=False,
        # A command flag must never be read as an abbreviation of ours (`--a` as `--address`).
        allow_abbrev=False,
    )
    parser.add_argument("-h", "--help", action="store_true", help="this help, or with a command, the command's too")
    parser.add_argument("command", nargs="?", choices=["tune", "falsify"])
    parser.add_argument("--address", default=None, help="the cluster (auto, host:6379, ray://host:10001; default: RAY_ADDRESS or a new local one)")
    parser.add_argument("--chunk-size", type=int, default=None, help="cells per task (default max(16, the actor threads, ceil(N / (4 actors))))")
    parser.add_argument("--in-flight", type=int, default=2, help="chunks queued per actor (default 2)")
    ours, rest = parser.parse_known_args(argv)
    if ours.command is None:
        if rest:
            parser.error(f"unrecognized arguments before the command: {' '.join(rest)}")
        parser.print_help()
        return 0 if ours.help else 2
    run = command_entry(ours.command)
    if ours.help:
        parser.print_help()
        print(f"\n{ours.command}'s own flags:\n", flush=True)
        return int(run([ours.command, "--help"]))
    settings = {"chunk_size": ours.chunk_size, "in_flight": ours.in_flight}
    try:
        check_settings(**settings)
    except ValueError as e:
        parser.error(str(e))
    # The cluster is joined at the first batch: the command's own bad input, --help or
    # --version, or a finished --resume, never waits for one.
    try:
        return int(_with_evaluator(None, ours.address, lambda ev: run([ours.command, *rest], ev), settings))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
