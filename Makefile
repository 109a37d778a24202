# The README's two commands: `make demo` and `make test`. Each sets itself up on a fresh machine.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.gdm-installed
PYTEST_ARGS ?=

.PHONY: setup demo test train data blocks benchmark clean-venv

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q -r requirements.txt
	$(PY) -m pip install --disable-pip-version-check -q --no-deps --no-build-isolation -e .
	@# setup.cfg sends console scripts to lib/gdm_ros (where `ros2 run` looks); link them onto the venv's PATH too.
	@for f in $(VENV)/lib/gdm_ros/*; do ln -sf "../lib/gdm_ros/$$(basename $$f)" $(VENV)/bin/; done
	@touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(VENV)/bin/gdm_demo

test: setup
	$(PY) -m pytest -q $(PYTEST_ARGS) test

clean-venv:
	rm -rf $(VENV)
