# Two entry points (README): `make demo` runs the main job on a small default, `make test` runs the tests.
# Both create .venv on first use and install torch's CPU wheel first, then the package with its extras.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test check lint install clean docs

# What ruff lints and formats; mypy's files are set in pyproject.toml ([tool.mypy]: the package).
LINTED := mbrl_gym tests examples benchmarks

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mbrl-gym demo

# The README's test command: lint, format and type checks first (seconds), then the suite.
test: check
	$(PY) -m pytest -n 2 --timeout 600 -q

check: $(STAMP)
	$(VENV)/bin/ruff check $(LINTED)
	$(VENV)/bin/ruff format --check $(LINTED)
	$(VENV)/bin/mypy

lint: check

docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

clean:
	rm -rf $(VENV) .pytest_cache
