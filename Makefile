# dbnlab — every target bootstraps .venv from environment.lock when it is missing or older than the lock.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.synced
UV_VERSION := $(shell sed -n 's/^uv==\([^ ]*\).*/\1/p' environment.lock)
PROFILE ?= paper
export UV_COMPILE_BYTECODE := 1
export UV_LINK_MODE := copy

.PHONY: env report test test-all lab bench lock clean-reports

env: $(STAMP)

$(STAMP): environment.lock pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@test -x $(BIN)/uv && $(BIN)/uv --version | grep -q "$(UV_VERSION)" || \
	  $(BIN)/python -m pip install --quiet --disable-pip-version-check "uv==$(UV_VERSION)"
	$(BIN)/uv pip sync --quiet --python $(BIN)/python environment.lock
	$(BIN)/uv pip install --quiet --python $(BIN)/python --no-deps -e .
	@touch $(STAMP)

## make report [PROFILE=smoke|paper] — the main job: every notebook through papermill into reports/
report: $(STAMP)
	$(BIN)/dbnlab report --profile $(PROFILE)

## make test — lint and the default (fast) test suite
test: $(STAMP)
	$(BIN)/ruff check $(wildcard src tests benchmarks)
	$(BIN)/python -m pytest

## make test-all — the default suite plus the slow tests
test-all: $(STAMP)
	$(BIN)/ruff check $(wildcard src tests benchmarks)
	$(BIN)/python -m pytest -m ""

## make lab — JupyterLab on 127.0.0.1 with the project's environment (token printed at start)
lab: $(STAMP)
	$(BIN)/python -m ipykernel install --sys-prefix --name dbnlab --display-name "dbnlab (.venv)" >/dev/null
	$(BIN)/jupyter lab --ip 127.0.0.1 --no-browser --notebook-dir notebooks $(if $(filter 0,$(shell id -u)),--allow-root,)

## make bench — benchmarks, one JSON object per line
bench: $(STAMP)
	@for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

## make lock — recompile environment.lock from pyproject.toml
lock:
	@test -x $(BIN)/uv || { $(PYTHON) -m venv $(VENV) && $(BIN)/python -m pip install --quiet uv; }
	$(BIN)/uv pip compile pyproject.toml --extra dev --generate-hashes --python-version 3.11 \
	  --python-platform x86_64-manylinux_2_28 --quiet -o environment.lock

clean-reports:
	rm -rf reports/*/ reports/*.html reports/*.ipynb reports/*.csv reports/*.json
	find reports -maxdepth 1 -name '*.md' ! -name README.md -delete
