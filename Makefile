# Developer tasks. Each target runs the same commands as the CI script .ci/run (a test checks that the
# lint and test recipes appear there verbatim); `make ci` runs .ci/run itself, in a fresh .venv.

.PHONY: develop fmt lint test bench ci

# Build the native module in release mode into the active venv, editable, with the test tools.
develop:
	maturin develop --release --extras test

fmt:
	cargo fmt --all
	ruff check --fix python tests benches
	ruff format python tests benches

lint:
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets --locked -- -D warnings
	RUSTDOCFLAGS="-D warnings" cargo doc --locked -p microvis-core --no-deps --document-private-items
	ruff check python tests benches
	ruff format --check python tests benches
	python -m mypy.stubtest microvis_rs._native
	python -m mypy python/microvis_rs

test:
	cargo test --locked -p microvis-core
	python -m pytest

# Timed runs against their baselines (see BENCHMARKS.md); run them on a quiet machine.
bench:
	python -m pytest benches --benchmark-enable --benchmark-only --benchmark-columns=min,median,mean,rounds

ci:
	bash .ci/run
