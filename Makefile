# Every target creates .venv on first use and installs what it needs.
# The robot runs Debian's CPython 3.11 (Raspberry Pi OS bookworm); where this machine has the
# same build, the venv uses it, so `make bench` times the control tick on the robot's interpreter
# (a self-compiled 3.11 here runs the same tick ~14 % slower).
PY ?= $(shell test -x /usr/bin/python3.11 && echo /usr/bin/python3.11 || echo python3.11)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench venv clean

$(STAMP): pyproject.toml
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY) (Python >= 3.11)"; exit 1; }
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[host,dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/tailright demo

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 tests

bench: $(STAMP)
	$(BIN)/pip install -q -e '.[host,dev,bench]'
	$(BIN)/python -m host_tools.bench

clean:
	rm -rf $(VENV) build *.egg-info
