# One command sets up and runs the demo (`make demo`), one sets up and runs the tests
# (`make test`). Both create the virtual environment and build the Rust extension on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.deps-stamp
BUILD_STAMP := $(VENV)/.build-stamp
RUST_SRC := $(shell find crates -name '*.rs' -o -name Cargo.toml) Cargo.toml pyproject.toml

.PHONY: setup build demo test test-rust test-python validate bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): pyproject.toml requirements-dev.txt | $(BIN)/python
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -r requirements-dev.txt
	touch $(STAMP)

$(BUILD_STAMP): $(STAMP) $(RUST_SRC)
	VIRTUAL_ENV=$(abspath $(VENV)) PATH=$(abspath $(BIN)):$$PATH $(BIN)/maturin develop --release -q
	touch $(BUILD_STAMP)

setup: $(BUILD_STAMP)
build: $(BUILD_STAMP)

demo: $(BUILD_STAMP)
	$(BIN)/ferrox demo --out runs/demo

test-rust:
	cargo test --release --workspace --exclude ferrox-py -q

test-python: $(BUILD_STAMP)
	$(BIN)/python -m pytest -q

test: $(BUILD_STAMP) test-rust test-python

# Full-size validation runs whose figures go into docs/validation.md.
validate: $(BUILD_STAMP)
	$(BIN)/python -m ferrox.validation --out runs/validation

bench: $(BUILD_STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) target runs
