# sarl: `make demo` runs the main job, `make test` runs the whole suite. Both create .venv if missing.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python

# TEST_WORKERS: pytest-xdist workers. Many system tests wait on processes and events rather than compute, so
# a 2-core machine runs 3 at once (README, "Tests").
TEST_WORKERS ?= 3
# PYTEST_ARGS: more pytest options, e.g. `make test PYTEST_ARGS="--record-cpu=cpu.json"` (tests/conftest.py)
PYTEST_ARGS ?=

.PHONY: demo test lint bench clean durations

$(VENV)/.base: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $@

$(VENV)/.test: $(VENV)/.base
	$(PY) -m pip install -q -e '.[test,cluster,view,ros2]'
	touch $@

demo: $(VENV)/.base
	$(VENV)/bin/sarl demo

test: $(VENV)/.test
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup $(PYTEST_ARGS)

# durations: run the suite once and record each test's seconds in tests/durations.json, the order it starts in
durations: $(VENV)/.test
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --record-durations

lint: $(VENV)/.test
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(VENV)/.base
	$(VENV)/bin/sarl bench env

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
