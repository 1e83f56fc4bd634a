# Two commands on a fresh machine:  `make demo`  and  `make test`. Each does its own setup.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: setup setup-train demo test bench bench-peers clean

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

# Saves each run under .benchmarks/; `make bench PYTEST_ARGS=--benchmark-compare` compares with the last.
bench: $(VENV)/.stamp-test
	$(BIN)/python -m pytest -q tests/benchmarks --benchmark-only --benchmark-autosave $(PYTEST_ARGS)

# Peers for `facemocap bench --peers` (the seed's dlib pipeline, MediaPipe face mesh): optional,
# in their own venv (they pin their own numpy/OpenCV), never facemocap dependencies. docs/benchmarks.md
PEERS_VENV := .venv-peers
$(PEERS_VENV)/bin/python:
	$(PYTHON) -m venv $(PEERS_VENV)
	$(PEERS_VENV)/bin/pip install -q dlib-bin face-recognition-models mediapipe==0.10.21

bench-peers: $(VENV)/.stamp-test $(PEERS_VENV)/bin/python
	$(BIN)/facemocap bench --peers --subscribers 1,16 $(BENCH_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
