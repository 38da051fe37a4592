# hemolib: `make run` runs the main job, `make test` the test suite; both set up .venv first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install run test benchmark clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test,cluster]"
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(PY) -m hemolib demo --out results/demo

test: $(STAMP)
	$(PY) -m pytest -n 2

benchmark: $(STAMP)
	$(PY) benchmarks/simulator_speed.py
	$(PY) benchmarks/tree_speed.py

clean:
	rm -rf results .pytest_cache
	find hemolib -name "*.nbi" -delete -o -name "*.nbc" -delete
