# Two entry points (README): `make demo` runs the main job on a small default, `make test` runs the tests.
# Both create .venv on first use and install torch's CPU wheel first, then the package with its extras.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint install clean docs

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mbrl-gym demo

test: $(STAMP)
	$(PY) -m pytest -n 2 --timeout 600 -q

lint: $(STAMP)
	$(VENV)/bin/ruff check mbrl_gym tests examples benchmarks

docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

clean:
	rm -rf $(VENV) .pytest_cache
