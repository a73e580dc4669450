# Two commands do everything on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-loaded lint bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	# MAVProxy for its system test, without its map, camera and terrain modules' dependencies
	# (vtk, opencv: about 1 GB); its console needs only those in the dev extra.
	$(BIN)/pip install -q --no-deps 'MAVProxy>=1.8.70'
	@echo "compiling the simulator's and the autopilot's kernels into numba's cache" \
	      "(once per machine: a minute or two, longer on a busy machine)"
	$(BIN)/python -m simulator --warm-cache & sim=$$!; \
	$(BIN)/python -m autopilot --warm-cache; ap=$$?; wait $$sim && exit $$ap
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m gcs demo --out out/demo --sensors realistic --estimator ekf

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/lint-imports
	$(BIN)/python -m pytest

# The system tests (real processes on loopback) on one core shared with a busy loop: a test
# whose verdict depends on the machine's speed fails here before it fails elsewhere.
test-loaded: $(STAMP)
	taskset -c 0 $(BIN)/python -c 'while True: pass' & hog=$$!; \
	trap 'kill $$hog' EXIT; \
	taskset -c 0 $(BIN)/python -m pytest -m system

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/lint-imports

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_inprocess.py

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache
