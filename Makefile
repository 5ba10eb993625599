# The two set-up commands of the README: `make demo` and `make test`.
# Both create .venv when missing and install torch 2.13.0 before everything else (TORCH_INDEX); the ray
# extra (~10 s, 81 MB wheel) lets `make test` run the `--backend ray` tests on a local Ray instance;
# the robot and devices extras (~15 s) let it drive piper_sdk, python-can, pygame and pynput for real.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# `make test` runs the suite on this many pytest-xdist workers (auto: one per CPU); the Ray tests
# share one worker (xdist_group "ray"). `make test TEST_WORKERS=0` runs it in one process.
TEST_WORKERS ?= auto
# Where pip finds torch's CPU build: empty = pip's own configuration (this project's machines have
# the CPU wheel in their find-links); elsewhere `make demo TORCH_INDEX=https://download.pytorch.org/whl/cpu`,
# since PyPI's Linux wheel of torch 2.13.0 is the multi-GB CUDA build.
TORCH_INDEX ?=
STAMP := $(VENV)/.unisteer-installed
export MUJOCO_GL ?= egl

.PHONY: demo test lint install clean

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
	$(PY) -m pip install -e '.[test,bench,ray,robot,devices]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/unisteer demo

test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

clean:
	rm -rf $(VENV) runs .pytest_cache
