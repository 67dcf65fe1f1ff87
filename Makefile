# One dev loop for people and CI. `make help` lists the targets.
.DEFAULT_GOAL := help
CARGO ?= cargo

help: ## List the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-10s %s\n", $$1, $$2}'

test: lint test-rust test-py ## Everything CI runs: fmt, clippy, rustdoc (-D warnings), Rust and Python tests

test-rust: ## Rust tests: unit, integration, doc tests, benches compiled and run once
	$(CARGO) test --workspace --all-targets
	$(CARGO) test --workspace --doc

lint: ## cargo fmt --check and clippy -D warnings
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --workspace --no-deps --quiet

tune: ## The main job on its built-in default problem
	$(CARGO) run --release --bin tune

bench: ## Criterion benchmarks (results go into BENCHMARKS.md by hand, with machine and commit)
	$(CARGO) bench --workspace

repro: ## Regenerate every figure and table into experiments/results/
	$(CARGO) run --release -p funnelbot-experiments --bin repro

fmt: ## Format the code
	$(CARGO) fmt --all

.PHONY: help test test-rust lint tune bench repro fmt

VENV ?= .venv
PY_TARGET_DIR ?= $(CURDIR)/target
PIP_PACKAGES = "maturin>=1.16,<2" gymnasium numpy pytest hypothesis mypy stable-baselines3 tqdm rich matplotlib

py-dev: ## Python venv (.venv) with funnelbot built in release mode (maturin develop)
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install -q $(PIP_PACKAGES)
	VIRTUAL_ENV=$(CURDIR)/$(VENV) CARGO_TARGET_DIR=$(PY_TARGET_DIR) $(VENV)/bin/maturin develop --release -m py/Cargo.toml

test-py: py-dev ## Python tests (tests/python) and the stub check, in the venv of py-dev
	$(CARGO) build --bin simulate
	FUNNELBOT_SIMULATE=$(CURDIR)/target/debug/simulate $(VENV)/bin/python -m pytest tests/python -q
	$(VENV)/bin/python -m mypy.stubtest funnelbot._core

.PHONY: py-dev test-py
