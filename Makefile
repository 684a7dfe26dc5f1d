# Two commands from a fresh clone (nothing installed but Python 3.11 and gcc):
#   make demo   the main job end to end on the embedded default (ROS 2 Jazzy wheels)
#   make test   lint (ruff, mypy on the core and the training layer, no figures in code), then the test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.cf_recognition-installed
# The venv prefix in the ament index, laid out as colcon installs a package: the marker,
# share/cf_recognition/{package.xml,config,launch} and lib/cf_recognition/<executables>, so
# `ros2 run`, `ros2 launch` and get_package_share_directory find the embedded install too.
# Data files are symlinks into the repository (an edit needs no re-install); executables are
# symlinks to the venv's console scripts. A new or removed file re-runs the step.
INDEX  := $(VENV)/share/ament_index/resource_index/packages/cf_recognition
SHARE_FILES := package.xml $(wildcard config/*.yaml launch/*.launch.py)
EXECUTABLES := recognizer recorder lwr_sim cf-recognition
# The embedded default has no distro to source: point the ament index at the venv prefix
# and keep DDS discovery on this machine unless the caller says otherwise.
export AMENT_PREFIX_PATH := $(abspath $(VENV))$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
# the slowest tests are listed after every run, to keep the suite within its time budget
PYTEST_ARGS ?= --durations=15
DEMO_ARGS ?=

.PHONY: venv lint test demo bench clean

venv: $(STAMP) $(INDEX)

$(STAMP): setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV) || { echo 'cannot create $(VENV): on Debian, apt-get install python3-venv' >&2; exit 1; }
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(PY) -m pip install --quiet -e '.[ros,sim,plots,test]'
	touch $@

$(INDEX): $(STAMP) resource/cf_recognition $(SHARE_FILES) Makefile
	rm -rf $(VENV)/share/cf_recognition $(VENV)/lib/cf_recognition
	mkdir -p $(dir $@) $(VENV)/lib/cf_recognition $(addprefix $(VENV)/share/cf_recognition/,config launch)
	for f in $(SHARE_FILES); do ln -s '$(CURDIR)/'$$f $(VENV)/share/cf_recognition/$$f || exit 1; done
	for e in $(EXECUTABLES); do test -x $(VENV)/bin/$$e && ln -s ../../bin/$$e $(VENV)/lib/cf_recognition/$$e || exit 1; done
	cp resource/cf_recognition $@

# ruff.toml configures ruff, setup.cfg's [mypy] section mypy (cf_recognition/core)
lint: venv
	$(VENV)/bin/ruff check cf_recognition cf_sim_bridge test bench
	bash .ci/no_figures_in_code
	$(VENV)/bin/mypy

test: lint
	$(PY) -m pytest -q $(PYTEST_ARGS) test

demo: venv
	$(VENV)/bin/cf-recognition demo $(DEMO_ARGS)

bench: venv
	$(PY) bench/bench_gmm.py

clean:
	rm -rf build install log out .pytest_cache
