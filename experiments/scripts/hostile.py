#!/usr/bin/env python3
"""Hostile-input run: attack the CLIs (`simulate`, `tune` with tiny budgets, `mintorque`),
`tune.toml`, checkpoints, the output directory and (optionally) the Python API, and print a
table of outcomes per category.

Each case is classified as
  clear  the right outcome: an input error (exit 2) whose message holds the expected words, or
         a success where success is right, with complete outputs;
  weak   refused, but the message lacks the expected words (or the exit code is not 2);
  crash  exit >= 101 or killed by a signal;
  nan    NaN or inf in an output file;
  lost   exit 0 where an error was due, or mixed / missing data;
  hang   no exit within the timeout (60 s).

Usage: python3 experiments/scripts/hostile.py [--bin-dir target/debug] [--python PYTHON]
Build the binaries first (`cargo build -p funnelbot-cli --bins`). `make test` runs it
(`tests/python/test_hostile.py`, about 25 s) and requires every case clear. Exit status 1 when
any crash, nan, lost or hang is found.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT = 60.0
NONFINITE = re.compile(r"(?i)(?<![a-z_])(nan|[+-]?inf(inity)?)(?![a-z_])")

TINY = """set = ["sim.duration=1.0"]
[search]
budget = 16
population = 8
seed = 3
[scenarios]
count = 1
[validation]
count = 1
substeps = 2
[certify]
epsilon = 0.2
delta = 0.01
[benchmark]
enabled = false
[rounds]
max = 0
"""


@dataclass
class Case:
    category: str
    name: str
    argv: list[str]
    # None: success is right; []: success or a clean failure (exit 1, e.g. no feasible point)
    # are both right; otherwise words the error message must hold.
    needles: list[str] | None
    outputs: list[Path] = field(default_factory=list)
    check: Callable[[], str | None] | None = None  # returns a "lost" reason
    setup: Callable[[], None] | None = None
    stdin: str | None = None
    # The right exit code of a refusal: 2 for bad input, 1 for a failure (an I/O error).
    code: int = 2


@dataclass
class Outcome:
    case: Case
    verdict: str
    detail: str


class Runner:
    def __init__(self, bins: Path, python: str | None, work: Path):
        self.bins, self.python, self.work = bins, python, work
        self.cases: list[Case] = []
        self.n = 0

    def path(self, name: str) -> Path:
        self.n += 1
        p = self.work / f"{self.n:03d}-{name}"
        return p

    def bin(self, name: str) -> str:
        return str(self.bins / name)

    def add(self, *args, **kw) -> Case:
        c = Case(*args, **kw)
        self.cases.append(c)
        return c

    def tune_config(self, name: str, text: str) -> Path:
        d = self.path(name)
        d.mkdir(parents=True)
        p = d / "tune.toml"
        p.write_text(text)
        return p


def run_case(c: Case) -> Outcome:
    if c.setup:
        c.setup()
    start = time.monotonic()
    try:
        proc = subprocess.Popen(
            c.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.PIPE if c.stdin is not None else subprocess.DEVNULL,
            text=True,
            errors="replace",
            start_new_session=True,
        )
        out, err = proc.communicate(c.stdin, timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return Outcome(c, "hang", f"no exit after {TIMEOUT:.0f} s")
    code = proc.returncode
    elapsed = time.monotonic() - start
    first = (err.strip().splitlines() or [""])[-1][:160]
    if code < 0 or code >= 101:
        return Outcome(c, "crash", f"exit {code}: {first}")
    for p in c.outputs:
        files = [p] if p.is_file() else sorted(x for x in p.rglob("*") if x.is_file()) if p.is_dir() else []
        for f in files:
            # checkpoint.json is solver state, where ±inf is a value (an infeasible candidate's
            # fitness), written as a string so that it round-trips; it is not an output.
            if f.suffix not in (".csv", ".json", ".toml", ".md") or f.name == "checkpoint.json":
                continue
            text = f.read_text(errors="replace")
            m = NONFINITE.search(text)
            if m:
                return Outcome(c, "nan", f"{f.name}: `{m.group(0)}`")
    if c.check:
        lost = c.check()
        if lost:
            return Outcome(c, "lost", lost)
    if c.needles == [] and code in (0, 1):
        return Outcome(c, "clear", f"exit {code} in {elapsed:.1f} s: {first}")
    if c.needles is None:
        if code == 0:
            return Outcome(c, "clear", f"ok in {elapsed:.1f} s")
        return Outcome(c, "weak", f"exit {code} where success was right: {first}")
    if code == 0:
        return Outcome(c, "lost", f"exit 0 where an error was due: {out.strip()[:120]}")
    missing = [n for n in c.needles if n.lower() not in err.lower()]
    if code != c.code or missing:
        return Outcome(c, "weak", f"exit {code}, missing {missing}: {first}")
    return Outcome(c, "clear", first)


def cli_cases(r: Runner) -> None:
    sim, tune, mt = r.bin("simulate"), r.bin("tune"), r.bin("mintorque")
    pre = ["--preset", "paper-exp-sine-pcc"]
    cat = "simulate --set"
    deep = ".".join(["a"] * 50000)
    for name, s, needles in [
        ("deep dotted path", f"{deep}=1", ["depth"]),
        ("unknown key", "sim.durations=1", ["durations"]),
        ("wrong type", "sim.duration=\"x\"", ["duration"]),
        ("negative duration", "sim.duration=-1", ["sim.duration"]),
        ("nan duration", "sim.duration=nan", ["sim.duration"]),
        ("huge duration", "sim.duration=1e12", ["sim.duration"]),
        ("zero sample period", "sim.sample_period=0", ["sim.sample_period"]),
        ("substeps 1e9", "sim.substeps=1000000000", ["sim.substeps"]),
        ("k of length 3", "controller.k=[1,2,3]", ["controller.k"]),
        ("funnel without kind", "controller.funnel.rho0=[1,1]", ["controller.funnel", "kind"]),
        ("unknown controller kind", "controller.kind=\"lqr\"", ["lqr"]),
        ("value with a newline", "sim.duration=1\nsim.seed=2", ["sim.duration"]),
        ("empty key", "sim..duration=1", ["empty key"]),
        ("no equals sign", "sim.duration", ["key.path=value"]),
        ("unknown preset of plant", "plant.preset=\"nope\"", ["nope"]),
        ("negative mass", "plant.mass=[-1,1]", ["plant.mass"]),
    ]:
        r.add(cat, name, [sim, *pre, "--set", s], needles)
    # A reference whose speed overflows is refused up front (its derivatives are not finite).
    r.add(cat, "omega 1e200", [sim, *pre, "--set", "reference.omega=[1e200,1e200]"], ["reference"])
    cat = "simulate divergence"
    for name, s in [
        ("omega 1e150", "reference.omega=[1e150,1e150]"),
        ("gamma 1e300", "controller.adaptation.gamma=1e300"),
        ("disturbance 1e300", "disturbance.scale=1e300"),
    ]:
        out = r.path("traj") / "t.csv"
        r.add(cat, name, [sim, *pre, "--set", s, "--set", "sim.duration=1", "--set", "sim.log_period=0.01",
                          "--out", str(out)], None, outputs=[out], check=None)
    cat = "writer"
    d = r.path("writer")
    d.mkdir(parents=True)
    base = [sim, *pre, "--set", "sim.duration=0.5", "--set", "sim.log_period=0.01"]
    fifo = d / "fifo"
    link = d / "link"

    def mkspecial() -> None:
        if not fifo.exists():
            os.mkfifo(fifo)
        if not link.is_symlink():
            link.symlink_to(d / "target")

    def no_tmp() -> str | None:
        left = [p.name for p in d.rglob("*.tmp")]
        return f"temporary files left: {left}" if left else None

    r.add(cat, "--out an existing directory", [*base, "--out", str(d)], ["directory"], check=no_tmp)
    r.add(cat, "--out newdir/", [*base, "--out", str(d / "newdir") + "/"], ["directory"], check=no_tmp)
    r.add(cat, "--out .", [*base, "--out", "."], ["directory"], check=no_tmp)
    r.add(cat, "--out /dev/null", [*base, "--out", "/dev/null"], ["device"], check=lambda: None if
          Path("/dev/null").is_char_device() else "/dev/null replaced")
    r.add(cat, "--out a FIFO", [*base, "--out", str(fifo)], ["FIFO"], setup=mkspecial, check=no_tmp)
    r.add(cat, "--out a symlink", [*base, "--out", str(link)], ["symbolic link"], setup=mkspecial,
          check=lambda: None if link.is_symlink() else "symlink replaced")
    r.add(cat, "--out in a new directory", [*base, "--out", str(d / "new" / "t.csv")], None,
          outputs=[d / "new"], check=lambda: None if (d / "new" / "t.csv").is_file() else "no CSV written")
    r.add(cat, "--out under a file", [*base, "--out", str(d / "new" / "t.csv" / "x.csv")], ["t.csv` is a file"],
          check=no_tmp)
    full = "/dev/full"
    if os.path.exists(full):
        r.add(cat, "--out /dev/full", [*base, "--out", full], ["device"])
    r.add(cat, "write past ulimit -f", ["sh", "-c", "ulimit -f 8 && trap '' XFSZ && exec \"$0\" \"$@\"",
          *base, "--set", "sim.duration=2", "--set", "sim.log_period=0.001", "--out", str(d / "big.csv")],
          ["big.csv", "too large"], check=no_tmp, code=1)

    cat = "file inputs"
    missing = r.path("missing.toml")
    r.add(cat, "simulate --config missing", [sim, "--config", str(missing)], ["missing.toml", "no such file"])
    r.add(cat, "simulate --config a directory", [sim, "--config", str(d)], ["directory"])
    r.add(cat, "tune --config missing", [tune, "--config", str(missing)], ["missing.toml", "no such file"])
    r.add(cat, "tune --config a directory", [tune, "--config", str(d)], ["directory"])
    binary = r.path("binary.toml")
    binary.write_bytes(b"\xff\xfe\x00\x80")
    r.add(cat, "tune --config binary", [tune, "--config", str(binary)], ["binary.toml", "utf-8"])
    r.add(cat, "tune --resume empty dir", [tune, "--resume", str(d / "new")], ["checkpoint.json"])
    r.add(cat, "torque table missing", [sim, "--set", "controller.kind=\"open_loop\"", "--set",
          "controller.torque_table=\"nope.csv\"", *pre], ["nope.csv"])

    cat = "CLI flags"
    r.add(cat, "tune --threads 0", [tune, "--threads", "0"], ["--threads"])
    r.add(cat, "tune --threads 100000", [tune, "--threads", "100000"], ["--threads"])
    r.add(cat, "tune --budget 0", [tune, "--budget", "0", "--dump-config"], ["search.budget"])
    r.add(cat, "tune --budget 1e15", [tune, "--budget", "1000000000000000", "--dump-config"], ["limits.budget"])
    r.add(cat, "tune --controller lqr", [tune, "--controller", "lqr"], ["lqr"])
    r.add(cat, "mintorque --dt -0.01", [mt, *pre, "--dt", "-0.01"], ["dt"])
    r.add(cat, "mintorque --dt 0", [mt, *pre, "--dt", "0"], ["dt"])
    r.add(cat, "mintorque --margin 1", [mt, *pre, "--margin", "1"], ["margin"])
    r.add(cat, "mintorque --dt not a multiple", [mt, *pre, "--dt", "0.0015"], ["dt"])
    short = [mt, *pre, "--set", "sim.duration=1"]
    r.add(cat, "mintorque mass 1e12 (infeasible, not invalid)", [*short, "--set", "plant.mass=[1e12,1e12]"], [])
    r.add(cat, "mintorque payload 1e300", [*short, "--set", "plant.payload=1e300"], ["plant"])
    r.add(cat, "mintorque viscous friction 1e200", [*short, "--set", "plant.viscous_friction=[1e200,1e200]"],
          ["plant"])
    for b in ("simulate", "tune", "mintorque"):
        r.add(cat, f"{b} --help", [r.bin(b), "--help"], None)


def tune_toml_cases(r: Runner) -> None:
    tune = r.bin("tune")
    cat = "tune.toml"
    rows = [
        ("initial_error 1e308", "[scenarios]\ninitial_error = 1e308", ["scenarios.initial_error"]),
        ("initial_error inf", "[scenarios]\ninitial_error = inf", ["scenarios.initial_error"]),
        ("initial_error nan", "[scenarios]\ninitial_error = nan", ["scenarios.initial_error"]),
        ("initial_error negative", "[scenarios]\ninitial_error = -0.1", ["scenarios.initial_error"]),
        ("initial_error outside the funnel", "[scenarios]\ninitial_error = 1.0", ["scenarios", "corner"]),
        ("velocity_cutoff_hz 0", "[scenarios]\nvelocity_cutoff_hz = 0.0", ["velocity_cutoff_hz"]),
        ("encoder_resolution -1", "[scenarios]\nencoder_resolution = -1.0", ["encoder_resolution"]),
        ("reference_offset ±1e308", "[scenarios]\nreference_offset = [-1e308, 1e308]", ["reference_offset"]),
        ("payload 1e300", TINY.replace("count = 1\n[v", "count = 1\npayload = [0.0, 1e300]\n[v"),
         ["scenarios", "not finite"]),
        ("validation.substeps 20000", "[validation]\nsubsteps = 20000", ["validation.substeps"]),
        ("duplicate params", "[[search.params]]\npath = \"controller.k[1]\"\nlo = 1.0\nhi = 2.0\n"
         "[[search.params]]\npath = \"controller.k[1]\"\nlo = 1.0\nhi = 3.0", ["given twice"]),
        ("typo in params path", "[[search.params]]\npath = \"controler.k[1]\"\nlo = 1.0\nhi = 2.0", ["controler"]),
        ("typo in set", "set = [\"controler.k[1]=2\"]", ["controler"]),
        ("scenarios.count 1e11", "[scenarios]\ncount = 100000000000", ["limits.scenarios"]),
        ("validation.count 1e11", "[validation]\ncount = 100000000000", ["limits.scenarios"]),
        ("search.budget 1e12", "[search]\nbudget = 1000000000000", ["limits.budget"]),
        ("search.population 1e9", "[search]\npopulation = 1000000000", ["limits.population"]),
        ("search.population 1", "[search]\npopulation = 1", ["search.population"]),
        ("search.restarts 1000", "[search]\nrestarts = 1000", ["search.restarts"]),
        ("search.sigma0 -1", "[search]\nsigma0 = -1.0", ["search.sigma0"]),
        ("sim.duration 1e7", "set = [\"sim.duration=1e7\"]", ["sim.duration"]),
        ("margin nan", "margin = nan", ["margin"]),
        ("validation.seed = scenarios.seed", "[validation]\nseed = 7", ["validation.seed"]),
        ("benchmark.dt negative", "[benchmark]\ndt = -0.01", ["benchmark.dt"]),
        ("falsify.budget 0", "[falsify]\nbudget = 0", ["falsify.budget"]),
        ("falsify.budget 1e12", "[falsify]\nbudget = 1000000000000", ["falsify.budget"]),
        ("falsify.corner_limit 1000", "[falsify]\ncorner_limit = 1000", ["falsify.corner_limit"]),
        ("rounds.max 1e6", "[rounds]\nmax = 1000000", ["rounds.max"]),
        ("rounds.sigma0 nan", "[rounds]\nsigma0 = nan", ["rounds.sigma0"]),
        ("search.x0 wrong length", "[search]\nx0 = [1.0]", ["search.x0"]),
        ("search.x0 nan", "[search]\nx0 = [nan]", ["search.x0"]),
        ("counterexample payload nan", "[[counterexamples]]\nname = \"c\"\ndeviation = { payload = nan }",
         ["counterexamples[1]"]),
        ("unknown key", "[search]\nbudgett = 10", ["budgett"]),
        ("unknown table", "[limit]\nbudget = 10", ["limit"]),
        ("100k-deep TOML", "a = " + "[" * 100000 + "]" * 100000, ["tune.toml"]),
    ]
    for name, text, needles in rows:
        p = r.tune_config("tomls", text)
        r.add(cat, name, [tune, "--config", str(p), "--out", str(p.parent / "out")], needles,
              outputs=[p.parent / "out"],
              check=None if needles == [] else
              lambda d=p.parent / "out": None if not (d / "result.json").exists() else "a result was written")


def checkpoint_cases(r: Runner) -> None:
    tune = r.bin("tune")
    cat = "checkpoint"
    src = r.path("ck-src")
    cfg = r.tune_config("ck-cfg", TINY)
    subprocess.run([tune, "--config", str(cfg), "--out", str(src), "--stop-after-generations", "1"],
                   capture_output=True, check=True, timeout=TIMEOUT)
    doc = json.loads((src / "checkpoint.json").read_text())

    def edited(name: str, edit: Callable[[dict], None], needles: list[str]) -> None:
        d = r.path("ck")
        d.mkdir(parents=True)
        e = json.loads(json.dumps(doc))
        edit(e)
        (d / "checkpoint.json").write_text(json.dumps(e))
        r.add(cat, name, [tune, "--resume", str(d)], needles, outputs=[d],
              check=lambda: None if not (d / "result.json").exists() else "resumed an edited checkpoint")

    dist = lambda e: e["solver"]["run"]["distribution"]  # noqa: E731
    # An edited solver state is refused by the hash of the whole content before its invariants
    # are checked (the invariant checks themselves are tested in tuner/tests/checkpoint.rs).
    edited("short mean vector", lambda e: dist(e)["mean"].pop(), ["content_hash"])
    edited("sigma negative", lambda e: dist(e).__setitem__("sigma", -1.0), ["content_hash"])
    edited("mean moved (invariants kept)", lambda e: dist(e)["mean"].__setitem__(0, dist(e)["mean"][0] + 1e-3),
           ["content_hash"])
    edited("unknown version", lambda e: e.__setitem__("version", 99), ["version"])
    edited("no version", lambda e: e.pop("version"), ["version"])
    edited("extra key", lambda e: e.__setitem__("extra", 1), ["extra"])
    edited("scenarios.count 1e6 (hash kept)", lambda e: e["config"]["scenarios"].__setitem__("count", 1000000),
           ["config_hash"])
    edited("budget edited", lambda e: e["config"]["search"].__setitem__("budget", 17), ["config_hash"])
    edited("controller edited", lambda e: e["config"].__setitem__("controller", "smc"), ["config_hash"])
    d = r.path("ck-trunc")
    d.mkdir(parents=True)
    (d / "checkpoint.json").write_text((src / "checkpoint.json").read_text()[:200])
    r.add(cat, "truncated file", [tune, "--resume", str(d)], ["checkpoint.json"])
    d = r.path("ck-ok")
    shutil.copytree(src, d)
    r.add(cat, "unedited resume", [tune, "--resume", str(d)], None, outputs=[d],
          check=lambda d=d: None if (d / "result.json").exists() else "no result.json")
    d = r.path("ck-dump")
    shutil.copytree(src, d)
    r.add(cat, "--resume --dump-config", [tune, "--resume", str(d), "--dump-config"], None,
          check=lambda d=d: None if not (d / "result.json").exists() else "--dump-config ran the job")


def outdir_cases(r: Runner) -> None:
    tune, falsify = r.bin("tune"), r.bin("falsify")
    cat = "output directory"
    cfg = r.tune_config("od-cfg", TINY)
    out = r.path("od-rerun")

    def killed_run() -> None:
        subprocess.run([tune, "--config", str(cfg), "--out", str(out), "--stop-after-generations", "1"],
                       capture_output=True, timeout=TIMEOUT)

    r.add(cat, "re-run with another seed", [tune, "--config", str(cfg), "--out", str(out), "--seed", "9"],
          ["another run", "--fresh"], setup=killed_run,
          check=lambda: None if json.loads((out / "checkpoint.json").read_text())["config"]["search"]["seed"] == 3
          else "the old checkpoint was overwritten")

    def seeds() -> str | None:
        s = {f: json.loads((out / f).read_text())["config"]["search"]["seed"] for f in ("checkpoint.json", "result.json")}
        return None if set(s.values()) == {9} else f"mixed seeds {s}"

    r.add(cat, "--fresh re-run", [tune, "--config", str(cfg), "--out", str(out), "--seed", "9", "--fresh"], None,
          outputs=[out], check=seeds)
    mixed = r.path("od-mixed")

    def mix() -> None:
        shutil.copytree(out, mixed)
        other = r.path("od-other")
        subprocess.run([tune, "--config", str(cfg), "--out", str(other), "--stop-after-generations", "1"],
                       capture_output=True, timeout=TIMEOUT)
        shutil.copy(other / "checkpoint.json", mixed / "checkpoint.json")

    r.add(cat, "--resume on a mixed directory", [tune, "--resume", str(mixed)], ["mixes two runs"], setup=mix)
    conc = r.path("od-concurrent")
    long_cfg = r.tune_config("od-long", TINY.replace("budget = 16", "budget = 400000"))
    holder: dict[str, subprocess.Popen] = {}

    def start_first() -> None:
        holder["p"] = subprocess.Popen([tune, "--config", str(long_cfg), "--out", str(conc), "--threads", "1"],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.monotonic()
        while not (conc / "checkpoint.json").exists() and time.monotonic() - t0 < TIMEOUT:
            time.sleep(0.02)

    def stop_first() -> str | None:
        p = holder["p"]
        p.kill()
        p.wait()
        return None

    r.add(cat, "two concurrent runs", [tune, "--config", str(long_cfg), "--out", str(conc)],
          ["another run is writing", "tune"], setup=start_first, check=stop_first)
    r.add(cat, "resume after kill -9 (stale lock)", [tune, "--resume", str(conc), "--stop-after-generations", "2"],
          None, outputs=[conc])

    # Inputs that are not regular files are refused unread; a table far wider than the schema
    # is refused at once (its error's location used to take minutes).
    r.add(cat, "tune --config /dev/zero", [tune, "--config", "/dev/zero", "--out", str(r.path("od-zero"))],
          ["not a regular file"])
    fifo = r.path("od-fifo")
    r.add(cat, "falsify --uncertainty FIFO", [falsify, "--preset", "paper-exp-sine-pcc",
          "--uncertainty", str(fifo), "--out", str(r.path("od-fifo-out"))], ["a FIFO"],
          setup=lambda: os.mkfifo(fifo))
    wide = r.path("od-wide.toml")
    r.add(cat, "a table of 50,000 unknown keys", [r.bin("simulate"), "--config", str(wide)], ["at most 256 keys"],
          setup=lambda: wide.write_text("[controller]\n" + "".join(f"k{i} = {i}\n" for i in range(50000))))

    # Nothing of the user's is deleted or written through: their own config in falsify's
    # counterexamples/, a file there under one of falsify's names, a symlinked lock.
    fx = r.path("od-user-files")

    def user_file() -> None:
        (fx / "counterexamples").mkdir(parents=True)
        (fx / "counterexamples" / "my-case.toml").write_text("# mine\n")

    def user_file_kept() -> str | None:
        kept = (fx / "counterexamples" / "my-case.toml").read_text() == "# mine\n"
        return None if kept else "falsify deleted or changed the user's my-case.toml"

    r.add(cat, "falsify keeps the user's counterexample file",
          [falsify, "--preset", "paper-exp-sine-pcc", "--set", "sim.duration=1", "--budget", "20", "--out", str(fx)],
          [], setup=user_file, check=user_file_kept, code=3)
    taken = r.path("od-taken-name")

    def taken_name() -> None:
        (taken / "counterexamples").mkdir(parents=True)
        (taken / "counterexamples" / "001.toml").write_text("# mine too\n")

    r.add(cat, "falsify refuses to replace a user's 001.toml",
          [falsify, "--preset", "paper-exp-sine-pcc", "--budget", "20", "--out", str(taken)],
          ["not a file of an earlier `falsify` run"], setup=taken_name,
          check=lambda: None if (taken / "counterexamples" / "001.toml").read_text() == "# mine too\n" else "replaced")
    sl = r.path("od-symlock")
    precious = r.path("od-precious.txt")

    def symlock() -> None:
        sl.mkdir(parents=True)
        precious.write_text("mine\n")
        os.symlink(precious, sl / "lock")

    r.add(cat, "a symlinked lock", [tune, "--config", str(cfg), "--out", str(sl)], ["not a regular file"],
          setup=symlock, check=lambda: None if precious.read_text() == "mine\n" else "wrote through the link")


# (name, code, needles): needles None = the code must succeed (exit 0); else a Python exception
# (exit 1) whose message holds every needle. Legal but absurd episodes must run with finite outputs.
PY_CASES = [
    ("deep override path", "funnelbot.simulate(preset='paper-exp-sine-pcc', overrides={'.'.join(['a']*50000): 1})",
     ["ValueError", "key.path=value", "characters)"]),
    ("reset disturbance 1e12", "import gymnasium as gym; e=gym.make('funnelbot/ScorbotResidual-v0'); "
     "e.reset(options={'disturbance_scale':1e12}); import math; o,rw,*_ ,info=e.step(e.action_space.sample()); "
     "assert all(math.isfinite(x) for x in [rw, *info['q'], *info['e']])", None),
    ("reset payload 1e300", "import gymnasium as gym; e=gym.make('funnelbot/ScorbotResidual-v0'); "
     "e.reset(options={'payload':1e300}); import math; o,rw,*_ ,info=e.step(e.action_space.sample()); "
     "assert all(math.isfinite(x) for x in [rw, *info['q'], *info['e']])", None),
    ("randomize initial_error 1e308", "import gymnasium as gym; "
     "e=gym.make('funnelbot/ScorbotResidual-v0', randomize={'initial_error': 1e308}); e.reset()",
     ["ValueError", "initial error", "1e308"]),
]


def python_cases(r: Runner) -> None:
    if not r.python:
        return
    for name, code, needles in PY_CASES:
        r.add("python API", name, [r.python, "-c", f"import funnelbot\n{code}"], needles, code=1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin-dir", type=Path, default=ROOT / "target" / "debug")
    ap.add_argument("--python", help="interpreter with funnelbot installed (skip the Python cases without it)")
    ap.add_argument("--keep", action="store_true", help="keep the scratch directory")
    args = ap.parse_args()
    for b in ("simulate", "tune", "mintorque", "falsify"):
        if not (args.bin_dir / b).is_file():
            sys.exit(f"{args.bin_dir / b} is missing: cargo build -p funnelbot-cli --bins")
    work = Path(tempfile.mkdtemp(prefix="funnelbot-hostile-"))
    r = Runner(args.bin_dir, args.python, work)
    for add in (cli_cases, tune_toml_cases, checkpoint_cases, outdir_cases, python_cases):
        add(r)
    outcomes = []
    for c in r.cases:
        o = run_case(c)
        outcomes.append(o)
        print(f"{o.verdict:6} {c.category:20} {c.name:40} {o.detail}", file=sys.stderr, flush=True)
    kinds = ["clear", "weak", "crash", "nan", "lost", "hang"]
    cats = list(dict.fromkeys(o.case.category for o in outcomes))
    print("\n| category | tried | " + " | ".join(kinds) + " |")
    print("|---|---|" + "---|" * len(kinds))
    for cat in [*cats, None]:
        sel = [o for o in outcomes if cat is None or o.case.category == cat]
        counts = [sum(o.verdict == k for o in sel) for k in kinds]
        label = "**total**" if cat is None else cat
        print(f"| {label} | {len(sel)} | " + " | ".join(map(str, counts)) + " |")
    bad = [o for o in outcomes if o.verdict in ("crash", "nan", "lost", "hang")]
    weak = [o for o in outcomes if o.verdict == "weak"]
    for title, sel in (("not handled", bad), ("weak", weak)):
        if sel:
            print(f"\n{title}:")
            for o in sel:
                print(f"- [{o.verdict}] {o.case.category} / {o.case.name}: {o.detail}")
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"\nscratch: {work}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
