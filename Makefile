# contiro: the two set-up commands of README.md.
#   make demo   full graph against the mock rig, writes runs/<timestamp>/report.md
#   make test   lint, type check and the whole test suite
# Both create or refresh .venv/ from the pinned requirements first.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.contiro-installed
PACKAGES := $(sort $(wildcard src/contiro_*))
# DDS stays on this machine; every run gets a domain of its own (tests reserve theirs per
# session, `contiro` per command).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export PYTHONUNBUFFERED := 1

.PHONY: demo test venv bench clean

venv: $(STAMP)

$(STAMP): requirements.txt $(wildcard src/*/setup.py) $(wildcard src/*/package.xml)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation \
	  $(addprefix -e ,$(PACKAGES))
	@# ament's setup.cfg installs executables in lib/<pkg>/ (where `ros2 run` looks);
	@# link them into bin/ as well so the venv has them on PATH.
	for exe in $(VENV)/lib/contiro_*/*; do ln -sf "$$PWD/$$exe" $(VENV)/bin/; done
	touch $(STAMP)

# `contiro` reserves a free ROS_DOMAIN_ID of its own unless the caller exported one.
demo: $(STAMP)
	$(PY) -m contiro_bringup.warmup
	$(VENV)/bin/contiro demo

test: $(STAMP)
	bash scripts/run_tests.sh

bench: $(STAMP)
	bash scripts/run_benches.sh

clean:
	rm -rf $(VENV) build install log runs .pytest_cache .mypy_cache .ruff_cache
