# sarl: `make demo` runs the main job, `make test` runs the whole suite. Both create .venv if missing.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python

.PHONY: demo test lint bench clean

$(VENV)/.base: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $@

$(VENV)/.test: $(VENV)/.base
	$(PY) -m pip install -q -e '.[test,cluster]'
	touch $@

demo: $(VENV)/.base
	$(VENV)/bin/sarl demo

test: $(VENV)/.test
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

lint: $(VENV)/.test
	$(VENV)/bin/ruff check .

bench: $(VENV)/.base
	$(VENV)/bin/sarl bench env

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
