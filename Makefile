# Every install step lives here: `make demo` and `make test` work from a fresh clone.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
LOCK    := requirements.lock
DEMO_MISSION := datasets/tamar-m5
DEMO_OUT     := results/demo

.PHONY: all venv lock demo test bench studies lint datasets table figures clean

all: test

$(BIN)/python:
	$(PY) -m venv $(VENV)

# The environment is exactly the committed lock (every package pinned, with hashes); the
# package itself goes in editable on top, with the build backend taken from the lock; then
# Numba compiles the model's, the slerp's, the IMU gate's and the CSV reader's loops once (cached in __pycache__).
$(STAMP): $(LOCK) pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --require-hashes -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 >/dev/null
	$(BIN)/python -c "from auvgraph.model import integrator; from auvgraph.graph import slerp; from auvgraph.io import plain_numbers; from factors import hampel; integrator.load(); slerp.load(); plain_numbers.load(); hampel.load()"
	touch $(STAMP)

# Re-resolve the lock from pyproject.toml. Pins already in the lock are kept unless named:
# `make lock UPGRADE=rerun-sdk` moves that one package (and what it needs) to the newest
# release the ranges allow; `make lock UPGRADE=all` moves everything. Then `make test`.
UPGRADE ?=
lock: | $(STAMP)
	$(BIN)/uv pip compile pyproject.toml --all-extras \
	    --generate-hashes --universal --fork-strategy fewest --python-version 3.11 \
	    --custom-compile-command "make lock" --quiet -o $(LOCK) \
	    $(if $(filter all,$(UPGRADE)),--upgrade,$(addprefix --upgrade-package ,$(UPGRADE)))

venv: $(STAMP)

demo: $(STAMP)
	RERUN_ANALYTICS=0 $(BIN)/auvgraph smooth $(DEMO_MISSION) --out $(DEMO_OUT) --rrd --force
	$(BIN)/auvgraph evaluate $(DEMO_MISSION) $(DEMO_OUT)
	@echo "Results: $(DEMO_OUT)/ (trajectory.csv, currents.csv, summary.json)"
	@echo "Rerun recording: $(DEMO_OUT)/recording.rrd  (open it with: $(BIN)/auvgraph view $(DEMO_OUT))"

test: $(STAMP)
	RERUN_ANALYTICS=0 MPLBACKEND=Agg $(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m benchmarks

studies: $(STAMP)
	$(BIN)/python -m benchmarks calibration thesis_ordering vehicle_sweep deep_descents false_lock model_mismatch

lint: $(STAMP)
	$(BIN)/ruff check auvgraph factors tests benchmarks

datasets: $(STAMP)
	$(BIN)/python -m auvgraph.sim.datasets --all

# The methods x missions table of the README (all methods on the six tamar missions and bluewater-500).
TABLE_MISSIONS := datasets/tamar-m1 datasets/tamar-m2 datasets/tamar-m3 datasets/tamar-m4 \
                  datasets/tamar-m5 datasets/tamar-m6 bluewater-500
table: $(STAMP)
	mkdir -p results
	$(BIN)/auvgraph identify datasets/trevallyn-id --out results/models/trevallyn-id.json --force > results/models-identify.log 2>&1 || (cat results/models-identify.log; false)
	$(BIN)/python -m auvgraph.experiments --missions $(TABLE_MISSIONS) --out results/table --readme README.md \
	    --extra-model "trevallyn-id model=results/models/trevallyn-id.json"
	for c in npsauv delphin2; do \
	    $(BIN)/python -m auvgraph.experiments --vehicle-class $$c --out results/table-$$c --readme README.md || exit 1; \
	done

# The README's figures: every method on tamar-m5, plotted by `auvgraph evaluate --plot`.
FIGURE_METHODS := graph thesis model-aided water-track unaided dvl
figures: $(STAMP)
	for m in $(FIGURE_METHODS); do \
	    $(BIN)/auvgraph --quiet smooth datasets/tamar-m5 --out results/figures/tamar-m5/$$m --method $$m --force || exit 1; \
	done
	$(BIN)/auvgraph evaluate datasets/tamar-m5 $(addprefix results/figures/tamar-m5/,$(FIGURE_METHODS)) --plot docs/figures

clean:
	rm -rf $(VENV) results
