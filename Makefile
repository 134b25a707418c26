# Two commands from a fresh clone: `make demo` and `make test`.
# The venv's interpreter: the distribution's own Python when it is 3.11 or newer and can make a
# venv, the one a robot's onboard computer runs the service on (docs/deploy.md); else the first
# python3 on PATH. `make PYTHON=...` chooses another; an existing .venv keeps the one it has.
PYTHON ?= $(shell /usr/bin/python3 -c 'import sys, ensurepip, venv; sys.exit(sys.version_info < (3, 11))' \
	2>/dev/null && echo /usr/bin/python3 || echo python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Tests import the project afresh in every SITL and service they start: let Python keep its
# bytecode (and pytest its rewritten test modules) even where the environment turns that off.
PYTEST := env -u PYTHONDONTWRITEBYTECODE $(PY) -m pytest

.PHONY: demo test check lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,plot]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/fplir-companion demo

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports
	$(PYTEST)

# The fast loop while editing: lint, types, layers and the unit tests (no sockets, no SITL),
# without the ones marked slow (closed-loop simulations, property tests, figures).
check: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports
	$(PYTEST) -q -m "not integration and not slow" tests/unit

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(VENV)/bin/fplir-companion bench
	$(PY) bench/bench_sitl.py
	$(PY) bench/bench_latency.py
	$(PY) bench/bench_service.py
	$(PY) bench/bench_ardupilot.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
