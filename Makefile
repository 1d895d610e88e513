# jaxlift: `make demo` runs the main job (default database + the paper's lift), `make test` the tests
# (all but those marked slow; `make test-all` every test). Each builds .venv from nothing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test test-all lint bench figures clean

$(BIN)/activate:
	@echo "== making the virtual environment $(VENV)"
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml $(BIN)/activate
	@echo "== installing jaxlift (editable) with its test and IPOPT extras into $(VENV)"
	$(BIN)/pip install --quiet -e '.[dev,ipopt]'
	touch $@

demo: $(VENV)/.installed
	@echo "== building the default lift database db/lifts.h5 (12 lifts), then the paper's lift and the model pictures"
	$(BIN)/jaxlift build-db --out db/lifts.h5
	$(BIN)/jaxlift info db/lifts.h5
	$(BIN)/jaxlift paper --out paper
	$(BIN)/jaxlift models --out figures

test: $(VENV)/.installed
	@echo "== running the tests not marked slow on two pytest-xdist workers (every test: make test-all)"
	$(BIN)/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder -m "not slow"

test-all: $(VENV)/.installed
	@echo "== running every test on two pytest-xdist workers (about 25 minutes on 2 cores)"
	$(BIN)/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder

lint: $(VENV)/.installed
	$(BIN)/ruff check jaxlift tests experiments tools

bench: $(VENV)/.installed
	$(BIN)/python experiments/bench_dynamics.py

clean:
	rm -rf $(VENV) figures paper .pytest_cache
