# beam_observer: two commands for a newcomer (`make demo`, `make test`).
# The first use creates .venv and installs requirements.txt (ROS 2 Jazzy
# wheels included) plus this package in editable mode.

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint clean

$(STAMP): requirements.txt setup.py
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements.txt
	$(VENV)/bin/pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $@

# The paper's experiment (N = 16, gamma in {0.8, 6, 12}), exact error dynamics.
demo: $(STAMP)
	$(PY) -m beam_observer simulate --config config/beam.yaml --modes 16 \
	    --gains 0.8 6 12 --t-end 20 --method sampled --dt 1e-3 --plot demo_error.png

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(PY) -m pytest -q -m linter

clean:
	rm -rf build install log .pytest_cache demo_error.png
