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

# `make results`: every published comparison (not part of `make test`; 1 h 43 min on 2 cores), each
# on the held-back seeds (docs/RESULTS.md "Seeds") and written into docs/RESULTS.md's generated
# block of its name from its stored runs (runs/results/NAME: a rerun resumes them). One part:
# `make results-fig13`. Order: the quick ones first, tables after the fig13/fig14 runs it reuses.
RESULTS_RUNS ?= 30
RESULTS_WORKERS ?= 2
RESULTS_OUT ?= runs/results
RESULTS_PARTS := fig10 fig11 fig13 fig14 tables estimators pursuit baselines channel-single \
	channel-paper
EXPERIMENT = $(BIN)/gcs-loc experiment
PUBLISH = $(BIN)/python -m gcs_loc.experiments.publish
HELDOUT = --seeds heldout --workers $(RESULTS_WORKERS)
# the channel sweep's whole grid is ~10 h here: the single-drone case with 10 runs of every
# channel, the paper mission with 8 runs of 8 channels (docs/RESULTS.md "Channel sweep")
CHANNEL_PAPER_1 = paper/*/iid,paper/*/iid-rx,paper/*/sh3-dc100,paper/*/sh6-dc20
CHANNEL_PAPER = $(CHANNEL_PAPER_1),paper/*/sh6-dc100,paper/*/sh6-dc300,paper/*/sh8-dc100,paper/*/sh6-dc100-rx
.PHONY: results $(addprefix results-,$(RESULTS_PARTS))

results: $(addprefix results-,$(RESULTS_PARTS))

results-fig10 results-fig11 results-fig13 results-fig14 results-tables results-estimators \
results-baselines: results-%: $(VENV)/.stamp-run
	$(EXPERIMENT) $* --runs $(RESULTS_RUNS) $(HELDOUT) --out $(RESULTS_OUT)/$*
	$(PUBLISH) $(RESULTS_OUT)/$* docs/RESULTS.md

results-tables: results-fig13 results-fig14

results-pursuit: $(VENV)/.stamp-run
	$(EXPERIMENT) baselines --mission missions/pursuit.yaml --methods 'ours,imm,mpc-cv' \
		--runs $(RESULTS_RUNS) $(HELDOUT) --out $(RESULTS_OUT)/pursuit
	$(PUBLISH) $(RESULTS_OUT)/pursuit docs/RESULTS.md --block pursuit

results-channel-single: $(VENV)/.stamp-run
	$(EXPERIMENT) channel --methods 'single/*' --runs 10 $(HELDOUT) \
		--out $(RESULTS_OUT)/channel-single
	$(PUBLISH) $(RESULTS_OUT)/channel-single docs/RESULTS.md --block channel-single

results-channel-paper: $(VENV)/.stamp-run
	$(EXPERIMENT) channel --methods '$(CHANNEL_PAPER)' --runs 8 $(HELDOUT) \
		--out $(RESULTS_OUT)/channel-paper
	$(PUBLISH) $(RESULTS_OUT)/channel-paper docs/RESULTS.md --block channel-paper

soak: $(VENV)/.stamp-dev
	$(BIN)/python -m benchmarks.bench_soak --hours 6

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
