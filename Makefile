# avg: two entry points for a fresh machine with Python 3.11 and make.
#   make demo   the whole pipeline on the simulator (QUICK=1 for a small first look)
#   make test   ruff + pytest
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
AVG    := $(BIN)/avg
STAMP  := $(VENV)/.installed-dev
DEMO   ?= datasets/demo
QUICK  ?=

export OMP_NUM_THREADS ?= 1
export PIP_DISABLE_PIP_VERSION_CHECK = 1

.PHONY: demo test test-all venv schema bench clean-demo

# torch first, pinned: an unpinned torch would pull a multi-GB CUDA build.
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "not slow"

test-all: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

schema: $(STAMP)
	$(BIN)/python -m avgcli.manifest.export

bench: $(STAMP)
	$(BIN)/python benchmarks/record_speed.py

ifeq ($(QUICK),1)
TAKES := --takes 4
else
TAKES :=
endif

demo: $(STAMP)
	@test -f $(DEMO)/manifest.json || $(AVG) init $(DEMO) --from datasets/paper
	$(AVG) record --dataset $(DEMO) --all $(TAKES)
	@echo "recorded into $(DEMO): $$(find $(DEMO)/raw -name '*.flac' | wc -l) clips"

clean-demo:
	rm -rf $(DEMO)
