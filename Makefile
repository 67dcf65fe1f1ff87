# One dev loop for people and CI. `make help` lists the targets.
.DEFAULT_GOAL := help
CARGO ?= cargo
VENV ?= .venv
PYTHON ?= python3

# The test command builds the workspace once in the dev profile (dependencies at opt-level 2, see
# Cargo.toml) and the Python module from the same artifacts: maturin sets two variables for
# pyo3's build script, so cargo must see the same values or it rebuilds pyo3 and everything above
# it. `.cargo/config.toml` gives plain `cargo` this project's values; on a machine whose Python
# differs, make exports that Python's signature (and plain cargo there rebuilds pyo3 once).
PYO3_SIGNATURE := $(shell $(PYTHON) -c 'import platform, sys; print(f"{sys.implementation.name}-{sys.version_info[0]}.{sys.version_info[1]}-{platform.architecture()[0]}")')
ifneq ($(PYO3_SIGNATURE),cpython-3.11-64bit)
export PYO3_ENVIRONMENT_SIGNATURE := $(PYO3_SIGNATURE)
endif

help: ## List the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-10s %s\n", $$1, $$2}'

# Creating the venv (two minutes cold: PyTorch, Ray, Pinocchio) is mostly unpacking wheels, so it
# runs in the background beside the Rust checks instead of before the Python tests (a shell job,
# not `make -j`: cargo then keeps its own parallelism); either failing fails the target.
test: ## Everything CI runs: fmt, clippy, rustdoc (-D warnings), Rust and Python tests, stub check
	$(MAKE) --no-print-directory $(VENV_STAMP) & venv=$$!; \
	$(MAKE) --no-print-directory lint test-rust; rust=$$?; \
	wait $$venv && test $$rust -eq 0
	$(MAKE) --no-print-directory test-py

test-fast: py-dev ## The inner loop: every crate's unit tests and the Python tests but the cluster and SB3 ones
	$(CARGO) test --workspace --lib
	$(VENV)/bin/python -m pytest tests/python -q -x --ignore=tests/python/test_distributed.py --ignore=tests/python/test_sb3.py

lint: ## cargo fmt --check, clippy -D warnings, rustdoc -D warnings
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --workspace --no-deps --quiet

test-rust: ## Rust tests: unit, integration, doc tests, benches compiled and run once
	$(CARGO) test --workspace --all-targets
	$(CARGO) test --workspace --doc

tune: ## The main job on its built-in default problem
	$(CARGO) run --release --bin tune

bench: ## Criterion benchmarks (results go into BENCHMARKS.md by hand, with machine and commit)
	$(CARGO) bench --workspace

repro: ## Regenerate every figure and table into experiments/results/
	$(CARGO) run --release -p funnelbot-experiments --bin repro

fmt: ## Format the code
	$(CARGO) fmt --all

.PHONY: help test test-fast test-rust lint tune bench repro fmt

# pin (Pinocchio) and example-robot-data: the independent rigid-body library and the URDF arms
# that tests/python/test_chain.py checks the serial chain against.
PIP_PACKAGES = "maturin>=1.16,<2" gymnasium numpy pytest pytest-xdist hypothesis mypy stable-baselines3 tqdm rich matplotlib "ray==2.61.*" pin example-robot-data

# The stamp is named by the package list, so a venv kept between runs (CI passes one outside the
# checkout: installing PyTorch for stable-baselines3 is most of a cold run) is refreshed exactly
# when the list changes.
VENV_STAMP := $(VENV)/.installed-$(shell echo '$(PIP_PACKAGES)' | sha1sum | cut -c1-12)

$(VENV_STAMP):
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q $(PIP_PACKAGES)
	touch $@

py-dev: $(VENV_STAMP) ## Python venv (.venv) with funnelbot built from the dev-profile artifacts (maturin develop)
	VIRTUAL_ENV=$(abspath $(VENV)) $(VENV)/bin/maturin develop -q -m py/Cargo.toml

py-release: $(VENV_STAMP) ## The same, with the release profile (fat LTO: for benchmarks and training)
	VIRTUAL_ENV=$(abspath $(VENV)) $(VENV)/bin/maturin develop -q --release -m py/Cargo.toml

test-py: py-dev ## Python tests (tests/python) and the stub check, in the venv of py-dev
	# The same target set as test-rust, so after it this builds nothing (`--bin simulate` alone
	# would resolve other dependency features and rebuild half the workspace).
	$(CARGO) build --workspace --all-targets
	# Two pytest workers, one test file each at a time (the Ray cluster's module fixture stays in
	# one process): 70 s instead of 92 s here.
	FUNNELBOT_SIMULATE=$(CURDIR)/target/debug/simulate $(VENV)/bin/python -m pytest tests/python -q -n 2 --dist loadfile
	$(VENV)/bin/python -m mypy.stubtest funnelbot._core

.PHONY: py-dev py-release test-py
