# jaxlift: `make demo` runs the main job (default database + the paper's lift), `make test` the tests. Both build .venv from nothing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test lint bench figures clean

$(BIN)/activate:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml $(BIN)/activate
	$(BIN)/pip install --quiet -e '.[dev,ipopt]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/jaxlift build-db --out db/lifts.h5
	$(BIN)/jaxlift info db/lifts.h5
	$(BIN)/jaxlift paper --out paper
	$(BIN)/jaxlift models --out figures

test: $(VENV)/.installed
	$(BIN)/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder

lint: $(VENV)/.installed
	$(BIN)/ruff check jaxlift tests experiments tools

bench: $(VENV)/.installed
	$(BIN)/python experiments/bench_dynamics.py

clean:
	rm -rf $(VENV) figures paper .pytest_cache
