# Two commands on a fresh machine:  `make demo`  and  `make test`. Each does its own setup.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: setup setup-train demo test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# Stamp files so setup reruns only when pyproject.toml changes.
$(VENV)/.stamp-run: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e .
	touch $@

$(VENV)/.stamp-test: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e '.[test,train]'
	touch $@ $(VENV)/.stamp-run

setup: $(VENV)/.stamp-run

# The daemon on the built-in synthetic face, with a live terminal view attached.
demo: $(VENV)/.stamp-run
	$(BIN)/facemocap demo

test: $(VENV)/.stamp-test
	$(BIN)/python -m pytest -q --benchmark-disable $(PYTEST_ARGS)

bench: $(VENV)/.stamp-test
	$(BIN)/python -m pytest -q tests/benchmarks --benchmark-only $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
