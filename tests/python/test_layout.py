"""The shape of the repository, checked like its behaviour.

- No import circle between the source files of any Rust crate or of the Python package: a
  lower layer never names a higher one. A Rust file's edges are the modules it names through
  `crate::a::b` or `super::x` (in `use` lines and in paths, outside comments and its unit-test
  module); a Python file's edges are its imports of other modules of its own package.
- Every repository path a document names (in backticks or as a link) exists.
- A source file over 800 lines says at its top why it reads better whole ("Why one file").

Plain text scans, no compiler: good enough to catch a module naming a higher layer's types.
"""

from __future__ import annotations

import os
import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SKIP = {"target", ".venv", ".git", "node_modules", "__pycache__", "results"}
MAX_LINES = 800


def walk(top: Path, suffix: str):
    for d, dirs, files in os.walk(top):
        dirs[:] = [x for x in dirs if x not in SKIP and not x.startswith(".")]
        for f in files:
            if f.endswith(suffix):
                yield Path(d) / f


def rust_crate_sources() -> list[Path]:
    return sorted(Path(d) / "src" for d, _, files in os.walk(ROOT) if "Cargo.toml" in files
                  and (Path(d) / "src").is_dir() and not (set(Path(d).relative_to(ROOT).parts) & SKIP))


def rust_module(src: Path, path: Path) -> tuple[str, ...] | None:
    parts = list(path.relative_to(src).with_suffix("").parts)
    if parts and parts[0] == "bin":
        return None  # binaries sit above their crate's library
    if parts and parts[-1] in ("mod", "lib", "main"):
        parts = parts[:-1]
    return tuple(parts)


def rust_edges(src: Path) -> dict[Path, dict[Path, set[str]]]:
    modules = {}
    for p in walk(src, ".rs"):
        m = rust_module(src, p)
        if m is not None:
            modules[m] = p
    edges: dict[Path, dict[Path, set[str]]] = defaultdict(lambda: defaultdict(set))
    for m, p in modules.items():
        text = re.sub(r"//.*", "", p.read_text(encoding="utf-8"))
        text = re.sub(r"#\[cfg\(test\)\]\s*mod\s+tests\s*\{.*", "", text, flags=re.S)
        for head, rest in re.findall(r"\b(crate|super)((?:::\w+)+)", text):
            names = [x for x in rest.split("::") if x]
            base = () if head == "crate" else m[:-1]
            for k in range(len(names), 0, -1):
                target = base + tuple(names[:k])
                if target in modules:
                    # A module naming its own ancestors' items is the parent's business.
                    if target != m and m[: len(target)] != target:
                        edges[p][modules[target]].add(names[-1])
                    break
    return edges


def python_edges(package: Path) -> dict[Path, dict[Path, set[str]]]:
    modules = {}
    for p in walk(package, ".py"):
        parts = list(p.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[tuple(parts)] = p
    edges: dict[Path, dict[Path, set[str]]] = defaultdict(lambda: defaultdict(set))
    for m, p in modules.items():
        here = m if p.name == "__init__.py" else m[:-1]
        for dots, name, imported in re.findall(
            r"^\s*from\s+(\.*)([\w.]*)\s+import\s+\(?([\w, *\n]+)\)?", p.read_text(encoding="utf-8"), re.M
        ):
            if dots:
                base = here[: len(here) - (len(dots) - 1)]
            elif name.split(".")[0] == package.name:
                base = ()
            else:
                continue
            target = base + tuple(x for x in name.split(".") if x)
            for item in [x.strip() for x in imported.replace("\n", ",").split(",") if x.strip()]:
                full = target + (item,)
                hit = full if full in modules else target if target in modules else None
                if hit is not None and hit != m and m[: len(hit)] != hit:
                    edges[p][modules[hit]].add(item)
    return edges


def circles(edges: dict[Path, dict[Path, set[str]]]) -> list[list[Path]]:
    """Strongly connected sets of two or more files (Tarjan)."""
    index: dict[Path, int] = {}
    low: dict[Path, int] = {}
    stack: list[Path] = []
    on: set[Path] = set()
    found: list[list[Path]] = []

    def visit(v: Path) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                found.append(sorted(scc))

    for v in list(edges):
        if v not in index:
            visit(v)
    return found


def describe(found: list[list[Path]], edges) -> str:
    lines = []
    for scc in found:
        lines.append(f"circle of {len(scc)} files:")
        for a in scc:
            for b, names in sorted(edges[a].items()):
                if b in scc:
                    lines.append(f"  {a.relative_to(ROOT)} -> {b.relative_to(ROOT)}: {', '.join(sorted(names))}")
    return "\n".join(lines)


def test_no_rust_crate_has_an_import_circle():
    sources = rust_crate_sources()
    assert len(sources) >= 6, sources  # env, the tuner's crates, experiments, py
    for src in sources:
        edges = rust_edges(src)
        found = circles(edges)
        assert not found, describe(found, edges)


def test_the_python_package_has_no_import_circle():
    edges = python_edges(ROOT / "py" / "python" / "funnelbot")
    found = circles(edges)
    assert not found, describe(found, edges)


def test_the_circle_finder_finds_a_planted_circle(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "lib.rs").write_text("mod a;\nmod b;\n")
    (src / "a.rs").write_text("use crate::b::Thing;\n")
    (src / "b.rs").write_text("use super::a::Other; // comment crate::lib\n")
    global ROOT
    old, ROOT = ROOT, tmp_path
    try:
        edges = rust_edges(src)
        found = circles(edges)
    finally:
        ROOT = old
    assert [sorted(p.name for p in scc) for scc in found] == [["a.rs", "b.rs"]]


# Documents and the repository paths they name (not CHANGELOG.md, which records old paths).
DOCS = ["README.md", "BENCHMARKS.md", *map(str, sorted((ROOT / "docs").glob("*.md"))),
        *map(str, sorted((ROOT / "experiments").rglob("*.md")))]
TOP = ("env/", "tuner/", "py/", "experiments/", "tests/", "docs/", ".ci/")
# Paths that runs create (outputs), not files of the repository.
GENERATED = ("experiments/results",)


def named_paths(text: str) -> set[str]:
    candidates = set(re.findall(r"`([^`\s]+)`", text)) | set(re.findall(r"\]\(([^)\s#]+)", text))
    out = set()
    for c in candidates:
        c = c.split("#")[0].rstrip(".,:;")
        if c.startswith(TOP) and not any(ch in c for ch in "*{}<>$") and not c.startswith(GENERATED):
            out.add(c)
    return out


def test_every_path_a_document_names_exists():
    missing = []
    for doc in DOCS:
        path = ROOT / doc
        if not path.exists():
            continue
        for named in sorted(named_paths(path.read_text(encoding="utf-8"))):
            # Links are relative to the document, backticked paths to the repository root.
            if not ((ROOT / named).exists() or (path.parent / named).exists()):
                missing.append(f"{path.relative_to(ROOT)} names {named}")
    assert not missing, "\n".join(missing)


def test_long_source_files_say_why_they_are_whole():
    long = []
    for top in ("env", "tuner", "py", "experiments", "tests"):
        for suffix in (".rs", ".py"):
            for p in walk(ROOT / top, suffix):
                lines = p.read_text(encoding="utf-8").splitlines()
                if len(lines) > MAX_LINES and not any("Why one file" in x for x in lines[:60]):
                    long.append(f"{p.relative_to(ROOT)}: {len(lines)} lines")
    assert not long, "\n".join(long)


def build_only_packages() -> set[str]:
    """Packages reachable from the workspace only through a proc macro or a build script."""
    import json
    import subprocess

    meta = json.loads(
        subprocess.run(
            ["cargo", "metadata", "--format-version", "1", "--locked"],
            cwd=ROOT,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
    )
    packages = {p["id"]: p for p in meta["packages"]}
    nodes = {n["id"]: n for n in meta["resolve"]["nodes"]}

    def proc_macro(pid: str) -> bool:
        return any("proc-macro" in t["kind"] for t in packages[pid]["targets"])

    runtime, stack = set(), list(meta["workspace_members"])
    while stack:
        pid = stack.pop()
        if pid in runtime:
            continue
        runtime.add(pid)
        for dep in nodes[pid]["deps"]:
            kinds = {k["kind"] for k in dep["dep_kinds"]}
            if kinds & {None, "dev"} and not proc_macro(dep["pkg"]):
                stack.append(dep["pkg"])
    return {p["name"] for p in meta["packages"]} - {packages[pid]["name"] for pid in runtime}


def test_the_build_time_crates_are_the_ones_built_unoptimised():
    """Cargo.toml builds every build-time-only package at opt-level 0 (and nothing else): a new
    proc macro or build helper is named there, a package that became a run-time dependency is
    not left unoptimised."""
    import tomllib

    profile = tomllib.loads((ROOT / "Cargo.toml").read_text())["profile"]["dev"]["package"]
    unoptimised = {name for name, p in profile.items() if p.get("opt-level") == 0}
    expected = build_only_packages()
    assert unoptimised == expected, (
        f"name in Cargo.toml: {sorted(expected - unoptimised)}; remove: {sorted(unoptimised - expected)}"
    )
