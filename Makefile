# omnizen: `make demo` and `make test` work on a fresh machine with nothing but the clone.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Debian packages: Mesa EGL for offscreen MuJoCo renders (the firmware's own list lives in
# drivers/firmware/install_deps.sh).
APT_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri
export MUJOCO_GL ?= egl
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup system-deps demo test bench lint firmware clean help

help:
	@echo "make demo    - set up and run the main job (Bug2 through the maze, headless)"
	@echo "make test    - set up and run the whole test suite"
	@echo "make bench   - run the benchmarks, results in benchmarks/results/"
	@echo "make lint    - ruff + mypy + import contracts (lint-imports)"
	@echo "make firmware- build the Arduino Mega firmware (avr-gcc)"

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	@touch $(STAMP)

setup: $(STAMP)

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
	$(BIN)/python -m pip install --quiet -e ".[dev,bench]"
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
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
