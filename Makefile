# One dev loop for people and CI. `make help` lists the targets.
.DEFAULT_GOAL := help
CARGO ?= cargo

help: ## List the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-10s %s\n", $$1, $$2}'

test: lint ## Everything CI runs: fmt, clippy -D warnings, rustdoc -D warnings, all tests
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

.PHONY: help test lint tune bench repro fmt
