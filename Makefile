# hip_jax: every command a user needs. `make test` and `make run` work on a fresh CPU-only machine.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
EXP ?= halfcheetah
AGENT ?= hip
SEEDS ?= 2
PRESET ?= smoke
ARGS ?=
BENCH_ARGS ?= --batches 1,64 --steps 20 --out -

.PHONY: install test run bench lint clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $@

# three workers on the 2 CI cores (compilation leaves a core idle now and then); whole files
# per worker so that module fixtures compile once; in the order of tests/conftest.py (longest
# first), not xdist's default of the files with the most tests first
TEST_ARGS ?= -n 3 --dist loadfile --no-loadscope-reorder --durations=25
test: install
	$(BIN)/python -m pytest -q $(TEST_ARGS) tests

run: install
	$(BIN)/python -m hip_jax.run --exp $(EXP) --agent $(AGENT) --seeds $(SEEDS) --preset $(PRESET) $(ARGS)

bench: install
	$(BIN)/python benchmarks/env_throughput.py $(BENCH_ARGS)

lint: install
	$(BIN)/ruff check src tests benchmarks studies

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
