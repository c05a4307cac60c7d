# Each target creates .venv and installs what it needs when missing, so that
# `make run` or `make test` works as the first command typed on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The versions the project was tested with (CPython 3.11, Linux x86_64), as pip constraints:
# pyproject.toml keeps ranges for library users, this file pins the whole set. `make lock`.
LOCK := requirements.lock
LOCK_TOOLS := .venv-lock

.PHONY: run test lint bench lock clean-venv campaign campaign-ci

# Another Python or machine than the lock's target gets pyproject's ranges (with a note).
$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	if $(BIN)/python -c 'import platform, sys; sys.exit(not (sys.version_info[:2] == (3, 11) and platform.machine() == "x86_64"))'; then \
	  $(BIN)/python -m pip install --quiet -c $(LOCK) -e '.[dev,fast,sweep]'; \
	else \
	  echo "note: $(LOCK) is for CPython 3.11 on x86_64; installing pyproject's ranges instead" >&2; \
	  $(BIN)/python -m pip install --quiet -e '.[dev,fast,sweep]'; \
	fi
	touch $(STAMP)

# run: the passivity report (the README's main job) into out/, the tool's own output folder,
# replaced on every run. One BLAS thread: the matrices are small and the machine is shared.
run: $(STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(BIN)/manikin report --out out --overwrite

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check src tests analyses benchmarks robots
	$(BIN)/lint-imports

bench: $(STAMP)
	$(BIN)/python benchmarks/step.py

# The reliability campaign (docs/campaign.md): 10 008 seeded tasks on a local Dask cluster of
# WORKERS processes into out/campaign; interrupted, `make campaign RESUME=1` finishes it.
# CHUNK tasks per Dask task: one scheduler round trip per 4 tasks (benchmarks/RESULTS.md).
WORKERS ?= 2
CHUNK ?= 4
campaign: $(STAMP)
	$(BIN)/manikin sweep reliability --out out/campaign --workers $(WORKERS) --chunk $(CHUNK) \
	  $(if $(RESUME),--resume,--overwrite)

# Its CI subset (200 tasks, 0.1 s each, synchronous scheduler): what tests/test_sweep_campaign.py
# runs inside `make test`, as a command.
campaign-ci: $(STAMP)
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(BIN)/manikin sweep reliability_ci \
	  --out out/campaign_ci --limit 200 --scheduler synchronous --overwrite

# lock: rewrite $(LOCK) from pyproject.toml with pip-compile (pip-tools, in its own venv
# $(LOCK_TOOLS)), pinned to the versions installed in .venv — the ones the tests ran with.
# After adding a dependency to pyproject.toml: `make lock` installs it, then pins it.
# `make lock UPGRADE=1`: newest versions allowed by pyproject's ranges instead (then `make test`).
lock: $(STAMP)
	test -x $(LOCK_TOOLS)/bin/pip-compile || \
	  { $(PYTHON) -m venv $(LOCK_TOOLS) && $(LOCK_TOOLS)/bin/python -m pip install --quiet pip-tools; }
	$(BIN)/python -m pip freeze --exclude-editable > $(VENV)/tested.txt
	CUSTOM_COMPILE_COMMAND="make lock" $(LOCK_TOOLS)/bin/pip-compile --quiet \
	  --extra dev --extra fast --extra sweep --strip-extras --no-emit-index-url --no-emit-find-links \
	  --no-emit-trusted-host $(if $(UPGRADE),,-c $(VENV)/tested.txt) -o $(LOCK).new pyproject.toml
	{ echo "# Lock of manikin's dependencies (pyproject.toml with extras dev, fast, sweep), used as pip"; \
	  echo "# constraints by the Makefile: pip install -c $(LOCK) -e '.[dev,fast,sweep]'."; \
	  echo "# Compiled for CPython $$($(BIN)/python -c 'import sys; print("%d.%d" % sys.version_info[:2])')" \
	    "on $$(uname -s) $$(uname -m); regenerate with \`make lock\`."; \
	  cat $(LOCK).new; } > $(LOCK)
	rm -f $(LOCK).new

clean-venv:
	rm -rf $(VENV)
