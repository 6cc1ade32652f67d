# Two commands that work from a fresh clone: `make simulate` (the document's chapter-6
# closed-loop run, plots and summary in out/chapter6) and `make test` (the test suite).
# Each sets up its own virtual environment first.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: setup test simulate benchmark clean

$(BIN)/airbearing: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

setup: $(BIN)/airbearing

test: setup
	$(BIN)/python -m pytest -n auto

simulate: setup
	$(BIN)/airbearing simulate --out out/chapter6

benchmark: setup
	$(BIN)/python benchmarks/bench_plant.py
	$(BIN)/python benchmarks/bench_estimator.py
	$(BIN)/python benchmarks/bench_cosim.py
	$(BIN)/python benchmarks/bench_campaign.py
	$(BIN)/python benchmarks/bench_replay.py

clean:
	rm -rf build out
