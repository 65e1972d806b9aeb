# Two commands matter: `make demo` and `make test`. Each creates .venv and installs what it needs.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
RUNTIME := $(VENV)/.installed-runtime
FULL := $(VENV)/.installed-full

.PHONY: demo dashboard test test-thorough bench falsify install model results clean browser screenshots

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# The runtime install: what a deployed controller needs (no torch).
$(RUNTIME): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e .
	touch $@

# Everything: training (torch==2.13.0, CPU build) and the test tools.
$(FULL): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e '.[train,dev]'
	touch $@ $(RUNTIME)

install: $(FULL)

demo: $(RUNTIME)
	$(BIN)/liftshield demo

# The demo at 10x real time with the dashboard on a fixed port: open http://127.0.0.1:8765/
# while it runs (about 4 minutes: one episode of each pattern), and for 2 minutes after.
dashboard: $(RUNTIME)
	$(BIN)/liftshield demo --speed 10 --episodes 1 --dashboard-port 8765 --linger 120

# The dashboard's browser tests drive Debian's chromium through Playwright (Playwright's own
# browser download cannot work here). Installed when missing; needs root, as CI runs.
CHROMIUM := /usr/bin/chromium

$(CHROMIUM):
	apt-get update -q
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends chromium

browser: $(CHROMIUM)

# The slowest tests are listed at the end, so a CI log says where the suite's time went.
test: $(FULL) $(CHROMIUM)
	$(BIN)/python -m pytest --durations=15

# The dashboard's screenshots in docs/img/, retaken by its browser tests (a plain `make test`
# writes them to a temporary folder).
screenshots: $(FULL) $(CHROMIUM)
	LIFTSHIELD_SCREENSHOTS=docs/img $(BIN)/python -m pytest -q tests/test_dashboard_browser.py

test-thorough: $(FULL)
	$(BIN)/python -m pytest --hypothesis-profile=thorough

bench: $(RUNTIME)
	$(BIN)/liftshield bench sim

# The falsifier's long budget (not in CI): 5,000 episodes per shape, 10x3 and 20x5, case files in
# runs/falsify (docs/shield.md, Falsifier). About 15-30 min on 2 cores.
falsify: $(RUNTIME)
	$(BIN)/liftshield falsify --budget-episodes 10000 --budget-s 7200 --jobs 2 --out runs/falsify

# The shipped policy and its results page (docs/training.md explains each step).
model: $(FULL)
	$(BIN)/liftshield train --out runs/default
	$(BIN)/liftshield export runs/default/checkpoint.pt --out models/default.onnx

results: $(FULL)
	$(BIN)/liftshield results --model models/default.onnx --out docs/results.md

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
