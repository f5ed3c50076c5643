# One command each: `make demo` (the paper's comparison end to end) and `make test`.
# Both run `make setup` first: an idempotent venv in .venv with pinned dependencies and the
# hydro packages in editable mode (console scripts in .venv/bin).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
PKGS := hydro_common hydro_model hydro_ros hydro_trajectory hydro_plant hydro_controller hydro_bag hydro_analysis hydro_bringup
STAMP := $(VENV)/.hydro-setup
# the ahead-of-time build of the compiled engine's kernels, redone when a kernel source changes
AOT_STAMP := $(VENV)/.hydro-aot
KERNEL_SRC := $(shell grep -l "@compiled" src/*/*/*.py) src/hydro_model/hydro_model/jit.py
OUT ?= out/demo

.PHONY: setup test demo lint bench clean

setup: $(STAMP) $(AOT_STAMP)
	@# byte-code of the sources written even where PYTHONDONTWRITEBYTECODE is set (imports then read it)
	@$(BIN)/python -m compileall -q src

$(STAMP): requirements.txt constraints.txt $(foreach p,$(PKGS),src/$(p)/setup.py src/$(p)/package.xml)
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt -c constraints.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation $(foreach p,$(PKGS),-e src/$(p))
	@touch $(STAMP)

# Redone when a kernel source changes (numba's cache is named after their digest, hydro_model.jit).
$(AOT_STAMP): $(STAMP) $(KERNEL_SRC)
	@# compile the numba kernels now (cached under hydro_model/__pycache__): the first run does not pay for it
	@echo "compiling the numba kernels (both hydro-sim engines; once per checkout, about a minute)"
	$(BIN)/hydro-sim --config config/wrist_3dof.yaml --duration 0.01 --engine reference --quiet --out $(VENV)/warmup >/dev/null
	@# and the delay prediction's (hydro_model.period from Python, as the controller node calls it)
	$(BIN)/hydro-sim --config config/wrist_3dof.yaml --duration 0.01 --engine reference --quiet --out $(VENV)/warmup \
	  --set controller.timing.actuation_delay=0.001 >/dev/null
	@# hydro-sim's compiled engine then runs without importing numba; without a C compiler it keeps the JIT
	@echo "building the compiled engine's kernels ahead of time (about a minute)"
	$(BIN)/python -m hydro_analysis.aot
	@touch $(AOT_STAMP)

test: setup
	$(BIN)/python -m pytest -q -rs test  # -rs: the reason of every skipped test

lint: setup
	$(BIN)/ruff check src test benchmarks
	$(BIN)/mypy

demo: setup
	$(BIN)/hydro-demo --config config/wrist_3dof.yaml --out $(OUT) --force

bench: setup
	$(BIN)/python benchmarks/bench_core.py

clean:
	rm -rf $(VENV) out build install log
