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

.PHONY: demo test check lint bench bench-goals clean lock lockcheck

# What a fresh machine installs is the lock (tools/lock.py says which file holds what), never
# the newest release of anything: the same commit installs the same packages today and in a month.
LOCK := requirements.lock
DEV_LOCK := requirements-dev.lock
LOCK_TOOLS := pip-tools==7.7.0
COMPILE = $(VENV)/bin/pip-compile --quiet --allow-unsafe --generate-hashes --all-build-deps \
	--strip-extras --no-emit-index-url --no-emit-find-links --no-emit-trusted-host

$(STAMP): pyproject.toml $(LOCK) $(DEV_LOCK)
	@$(PYTHON) tools/lock.py check
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --require-hashes -r $(DEV_LOCK)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

# Both locks again from pyproject.toml, on purpose: newer releases within its ranges.
lock:
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet $(LOCK_TOOLS)
	$(COMPILE) --upgrade --output-file $(LOCK) pyproject.toml
	$(COMPILE) --upgrade --extra test --extra plot --extra tune --constraint $(LOCK) --output-file $(DEV_LOCK) pyproject.toml
	$(PYTHON) tools/lock.py stamp

# Refuses, with one line, a lock that pyproject.toml no longer matches (even over a built venv).
lockcheck:
	@$(PYTHON) tools/lock.py check

demo: lockcheck $(STAMP)
	$(VENV)/bin/fplir-companion demo

# The unit tests are pure (no sockets, no clocks, no SITL): they run on both cores at once. The
# integration tests spend most of their time waiting on simulated vehicles, so three run at
# once; those that measure a rule of the service's wall clock run one at a time among them
# (tests/integration/conftest.py), and flights judged by their figures fly in lockstep.
test: lockcheck $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports
	$(PYTEST) -n 2 tests/unit
	$(PYTEST) -n 3 --dist loadgroup tests/integration

# The fast loop while editing: lint, types, layers and the unit tests (no sockets, no SITL),
# without the ones marked slow (closed-loop simulations, property tests, figures).
check: lockcheck $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports
	$(PYTEST) -q -n 2 -m "not integration and not slow" tests/unit

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(VENV)/bin/fplir-companion bench
	$(PY) bench/bench_sitl.py
	$(PY) bench/bench_latency.py
	$(PY) bench/bench_signing.py
	$(PY) bench/bench_tls.py
	$(PY) bench/bench_commands.py
	$(PY) bench/bench_service.py
	$(PY) bench/bench_flightlog.py
	$(PY) bench/bench_ardupilot.py --speeds 0.2,0.5 --winds still --joins

# The whole goals table (both airframes, three speeds, still air and four winds): about an hour.
bench-goals: $(STAMP)
	$(PY) bench/bench_ardupilot.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
