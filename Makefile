# gcs-loc: the two quick-start commands are `make demo` and `make test`.
# `make unit-fast`: the unit tests only (no `integration`/`slow` marks), under 2 min on 2 cores.
PY ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
export NUMBA_NUM_THREADS ?= 2

.PHONY: demo test lint unit unit-fast bench soak clean results

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.stamp-run: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e .
	touch $@

# MAVProxy (tests/service/test_forward.py runs it on a --forward port) without its GUI
# dependencies (opencv, vtk: ~1.3 GB); its console needs only pymavlink, pyserial and pillow
$(VENV)/.stamp-dev: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e '.[dev]'
	$(BIN)/pip install -q --no-deps MAVProxy==1.8.75
	touch $(VENV)/.stamp-run $@

demo: $(VENV)/.stamp-run
	$(BIN)/gcs-loc sim missions/quick.yaml

lint: $(VENV)/.stamp-dev
	$(BIN)/ruff check .

unit: $(VENV)/.stamp-dev
	$(BIN)/pytest -q

unit-fast: $(VENV)/.stamp-dev
	$(BIN)/pytest -q -m "not integration and not slow"

test: lint unit

bench: $(VENV)/.stamp-dev
	$(BIN)/python -m benchmarks

# `make results`: the published comparisons (not part of `make test`; ~50 min on 2 cores): the
# method against every baseline (30 paired runs) and the four optimisers (fig14, 30 runs), on
# the held-back seeds, written into docs/RESULTS.md's generated blocks (docs/RESULTS.md "Seeds").
RESULTS_RUNS ?= 30
RESULTS_WORKERS ?= 2
results: $(VENV)/.stamp-run
	$(BIN)/gcs-loc experiment baselines --runs $(RESULTS_RUNS) --seeds heldout \
		--workers $(RESULTS_WORKERS) --out runs/results/baselines
	$(BIN)/python -m gcs_loc.experiments.publish runs/results/baselines docs/RESULTS.md
	$(BIN)/gcs-loc experiment fig14 --runs $(RESULTS_RUNS) --seeds heldout \
		--workers $(RESULTS_WORKERS) --out runs/results/fig14
	$(BIN)/python -m gcs_loc.experiments.publish runs/results/fig14 docs/RESULTS.md

soak: $(VENV)/.stamp-dev
	$(BIN)/python -m benchmarks.bench_soak --hours 6

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
