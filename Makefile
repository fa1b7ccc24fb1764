# exotherm: two commands do everything on a fresh machine.
#   make test   - create .venv from the lock, run ruff and pytest
#   make quick  - create .venv, run the main job
PYTHON ?= python3.11
VENV ?= .venv
LOCK := requirements/lock-py311.txt
STAMP := $(VENV)/.installed

.PHONY: test lint pytest compat310 quick simulate bench clean

$(STAMP): pyproject.toml $(LOCK)
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -c $(LOCK) -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

pytest: $(STAMP)
	$(VENV)/bin/python -m pytest

# The model, task and Gymnasium env must also run on Python 3.10 + numpy 1.x + gymnasium 0.28.1.
VENV310 ?= .venv-py310
# pyenv's shim refuses python3.10 unless that version is selected: prefer the interpreter itself.
PYTHON310 ?= $(firstword $(wildcard $(HOME)/.pyenv/versions/3.10*/bin/python3.10) python3.10)
$(VENV310)/.installed: pyproject.toml requirements/lock-py310-light.txt
	test -x $(VENV310)/bin/python || $(PYTHON310) -m venv $(VENV310)
	$(VENV310)/bin/python -m pip install --quiet -r requirements/lock-py310-light.txt
	$(VENV310)/bin/python -m pip install --quiet --no-deps -e .
	touch $@

compat310: $(VENV310)/.installed
	cd tests/compat && ../../$(VENV310)/bin/python py310_smoke.py

test: lint pytest compat310

simulate: $(STAMP)
	$(VENV)/bin/exotherm simulate --out runs/simulate

quick: simulate

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) build src/*.egg-info
