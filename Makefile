# Quick start: `make demo` (the app on the bundled sample data) and `make test` (the suite).
VENV := .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl
export HF_HUB_OFFLINE ?= 1
export PYTHONUNBUFFERED := 1

.PHONY: setup demo test test-slow bench screenshots sample-data clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/ventura-viz app sample_data --workspace ventura_workspace

# Two pytest workers (pytest-xdist): the suite waits on browsers, child processes and servers
# for much of its time, so two share 2 cores well (13.5 min against 18-20 in one process).
# TEST_WORKERS=0 runs it in one process.
TEST_WORKERS ?= 2

test: setup
	$(VENV)/bin/lint-imports --no-cache
	$(PY) -m pytest -q -n $(TEST_WORKERS)

test-slow: setup
	$(PY) -m pytest -q -n $(TEST_WORKERS) -m "slow or not slow"

bench: setup
	@for b in benchmarks/*.py; do echo "== $$b"; $(PY) $$b --json || exit 1; done

screenshots: setup
	$(PY) apps/make_screenshots.py --out docs/images

sample-data: setup
	$(VENV)/bin/ventura-viz sample --out sample_data --episodes 10 --seed 7 --jobs 2 --overwrite

clean:
	rm -rf ventura_workspace .pytest_cache
