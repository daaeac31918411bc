# The two commands a user needs: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dcaswarm fly missions/demo_3.yaml -o out/demo_3 --sim

test: $(STAMP)
	$(BIN)/ruff check planner sim mavlink_bridge dcaswarm tests benchmarks
	$(BIN)/ruff format --check planner sim mavlink_bridge dcaswarm tests benchmarks
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check planner sim mavlink_bridge dcaswarm tests benchmarks
	$(BIN)/ruff format --check planner sim mavlink_bridge dcaswarm tests benchmarks
	$(BIN)/mypy

clean:
	rm -rf $(VENV) out .pytest_cache
