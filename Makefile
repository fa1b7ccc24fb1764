# exotherm: two commands do everything on a fresh machine.
#   make test   - create .venv from the lock, run ruff and pytest
#   make quick  - create .venv, run the main job (exotherm reproduce --preset quick)
PYTHON ?= python3.11
VENV ?= .venv
LOCK := requirements/lock-py311.txt
STAMP := $(VENV)/.installed

.PHONY: chromium test test-slow lint pytest compat310 quick simulate bench clean omnisafe test-omnisafe docs

$(STAMP): pyproject.toml $(LOCK)
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -c $(LOCK) -e '.[dev,docs]'
	touch $(STAMP)

# ruff, and the layer contracts of pyproject.toml ([tool.importlinter]) on the package's imports.
lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks docs/scripts docs/tutorials
	$(VENV)/bin/lint-imports --no-cache

# The fast suite: everything but the tests marked slow (pyproject's addopts deselects them), on
# PYTEST_WORKERS processes (pytest-xdist; whole files per worker, so module fixtures are built once;
# the JAX compile cache is shared; the 15 slowest tests are listed, to keep the suite within its
# 4 minutes). PYTEST_WORKERS=0 runs it in this process.
PYTEST_WORKERS ?= 2
pytest: $(STAMP)
	$(VENV)/bin/python -m pytest --durations=15 $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS) --dist loadfile)

# The slow end-to-end tests only (sweeps on Ray with a killed worker, reproduce, learning, the
# tutorials, the documentation site in headless Chromium: so the site is built first).
test-slow: $(STAMP) docs
	$(VENV)/bin/python -m pytest -m slow

# The documentation site (mkdocs.yml) into site/, offline, warnings as errors.  The tutorials
# (docs/tutorials/t*.py, jupytext) are executed first, one at a time, into docs/tutorials/*.ipynb
# (ignored), again only when a tutorial or the package changed; a tutorial whose cell raises or
# that lacks a declared figure leaves no notebook and stops the build.
TUTORIALS := $(sort $(wildcard docs/tutorials/t[0-9]*.py))
NOTEBOOKS := $(TUTORIALS:.py=.ipynb)
PKG_SRC := $(shell find src/exotherm -name '*.py' -o -name '*.yaml')
docs/tutorials/%.ipynb: docs/tutorials/%.py $(PKG_SRC) $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/python docs/scripts/tutorials.py $*
docs: $(STAMP) $(NOTEBOOKS)
	NO_MKDOCS_2_WARNING=1 DISABLE_MKDOCS_2_WARNING=true $(VENV)/bin/mkdocs build --strict --quiet

# Headless Chromium for tests/test_report_browser.py (report.html as a browser shows it):
# Debian's chromium-headless-shell, 18 packages without the recommended ones (needs root or sudo).
chromium:
	command -v chromium-headless-shell >/dev/null || { apt-get update -q && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends chromium-headless-shell; }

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

# The OmniSafe 0.5.0 reference backend (issue 5): its own Python 3.10 venv, pinned by its lock.
# pip's cache for it lives outside the checkout, keyed by the lock's hash (reused when present;
# the target also works from nothing).  exotherm goes in with --no-deps: light modules only, no JAX.
VENVOMNI ?= .venv-omnisafe
LOCKOMNI := requirements/lock-omnisafe-py310.txt
OMNICACHE = $(HOME)/.cache/exotherm/pip-omnisafe-$(shell sha256sum $(LOCKOMNI) | cut -c1-16)
$(VENVOMNI)/.installed: pyproject.toml $(LOCKOMNI)
	test -x $(VENVOMNI)/bin/python || $(PYTHON310) -m venv $(VENVOMNI)
	PIP_CACHE_DIR=$(OMNICACHE) $(VENVOMNI)/bin/python -m pip install --quiet --progress-bar off -r $(LOCKOMNI)
	$(VENVOMNI)/bin/python -m pip install --quiet --no-deps -e .
	$(VENVOMNI)/bin/python -c "import omnisafe, exotherm.omnisafe; print('omnisafe', omnisafe.__version__, 'ok')"
	touch $@

omnisafe: $(VENVOMNI)/.installed

# OmniSafe's own tests of the backend (tests/omnisafe is not collected by the main pytest).
test-omnisafe: $(VENVOMNI)/.installed
	$(VENVOMNI)/bin/python -m pytest -p no:cacheprovider tests/omnisafe

simulate: $(STAMP)
	$(VENV)/bin/exotherm simulate --out runs/simulate

# The main job: the whole study on a ~15-minute budget (train 7 algorithms x 3 seeds, evaluate,
# report to runs/quick/report/); rerun to resume after an interruption.
quick: $(STAMP)
	$(VENV)/bin/exotherm reproduce --preset quick --out runs/quick

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/env_throughput.py

clean:
	rm -rf $(VENV) build src/*.egg-info site docs/tutorials/*.ipynb
