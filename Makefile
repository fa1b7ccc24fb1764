# exotherm: two commands do everything on a fresh machine.
#   make test   - create .venv from the lock, run ruff and pytest
#   make quick  - create .venv, run the main job
PYTHON ?= python3.11
VENV ?= .venv
LOCK := requirements/lock-py311.txt
STAMP := $(VENV)/.installed

.PHONY: test lint pytest quick simulate bench clean

$(STAMP): pyproject.toml $(LOCK)
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -c $(LOCK) -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

pytest: $(STAMP)
	$(VENV)/bin/python -m pytest

test: lint pytest

simulate: $(STAMP)
	$(VENV)/bin/exotherm simulate --out runs/simulate

quick: simulate

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) build src/*.egg-info
