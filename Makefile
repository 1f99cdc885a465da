# omnizen: `make demo` and `make test` work on a fresh machine with nothing but the clone.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The tested versions: `make setup` installs these (`make lock` refreshes the file), and
# `make test-latest` runs the suite on the newest ones pyproject.toml allows instead.
LOCK := requirements/constraints.txt
PINS := requirements/pins.in
LOCK_VENV := .venv-lock
UV_VERSION := 0.13.8
LATEST_VENV := .venv-latest
# Debian packages: Mesa EGL for offscreen MuJoCo renders (the firmware's own list lives in
# drivers/firmware/install_deps.sh).
APT_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri
export MUJOCO_GL ?= egl
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup system-deps demo test test-latest bench lint lock firmware clean help

help:
	@echo "make demo    - set up and run the main job (Bug2 through the maze, headless)"
	@echo "make test    - set up and run the whole test suite"
	@echo "make bench   - run the benchmarks, results in benchmarks/results/"
	@echo "make lint    - ruff + mypy + import contracts (lint-imports)"
	@echo "make lock    - refresh $(LOCK) (UPGRADE=1: newest allowed versions)"
	@echo "make test-latest - the test suite on the newest versions pyproject.toml allows"
	@echo "make firmware- build the Arduino Mega firmware (avr-gcc)"

$(STAMP): pyproject.toml $(LOCK)
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]" -c $(LOCK)
	@touch $(STAMP)

setup: $(STAMP)

# Re-resolves the lock from pyproject.toml and $(PINS), keeping the versions it already names
# where they still fit; `make lock UPGRADE=1` moves every package to its newest allowed version.
lock:
	@test -x $(LOCK_VENV)/bin/uv || { $(PY) -m venv $(LOCK_VENV) && \
	  $(LOCK_VENV)/bin/python -m pip install --quiet uv==$(UV_VERSION); }
	$(LOCK_VENV)/bin/uv pip compile pyproject.toml --extra dev --extra bench -c $(PINS) \
	  --python-version 3.11 --custom-compile-command "make lock" $(if $(UPGRADE),--upgrade) \
	  --quiet -o $(LOCK)

# The suite on the newest versions the ranges allow, in a venv of its own, so that an upstream
# release breaks this named check before it reaches a user. First it names what differs from
# the lock.
test-latest: system-deps firmware
	@test -x $(LATEST_VENV)/bin/python || $(PY) -m venv $(LATEST_VENV)
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e ".[dev]"
	$(LATEST_VENV)/bin/python requirements/lock_diff.py $(LOCK)
	timeout --kill-after=30 3000 $(LATEST_VENV)/bin/python -m pytest -q

# Installs missing Debian packages only (idempotent; needs root, as on CI and dev machines).
system-deps:
	@missing=$$(for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages: $$missing"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null) \
	    || echo "warning: could not install $$missing (not root?): renders/firmware tests need them"; \
	fi

# The main job. The run's verdict is its result line (OK / FAILED); the test suite is what
# asserts success, so a robot that fails here is reported, not turned into a make error.
demo: setup system-deps
	@mkdir -p out
	$(BIN)/omnizen scenario maze --behaviour bug2 --speed max --plot out/demo.png \
	  || echo "demo: the robot did not reach the goal this time (result above, picture in out/demo.png)"

test: setup system-deps firmware
	@# A hard bound: a hang (even after the last test) fails here rather than at the CI limit.
	timeout --kill-after=30 3000 $(BIN)/python -m pytest -q

bench: setup system-deps firmware
	$(BIN)/python -m pip install --quiet -e ".[dev,bench]" -c $(LOCK)
	$(BIN)/python benchmarks/run_all.py

lint: setup
	$(BIN)/ruff check .
	$(BIN)/mypy stack sim drivers planners bridge
	$(BIN)/lint-imports

# The Mega 2560 firmware (avr-gcc) and the simavr harness the firmware-in-the-loop tests use.
firmware:
	bash drivers/firmware/install_deps.sh
	$(MAKE) -C drivers/firmware all simavr

clean:
	rm -rf $(VENV) $(LATEST_VENV) $(LOCK_VENV) out .pytest_cache .mypy_cache .ruff_cache
