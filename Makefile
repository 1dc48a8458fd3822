# avg: two entry points for a fresh machine with Python 3.11 and make.
#   make demo   the whole pipeline on the simulator (QUICK=1 for a small first look)
#   make test   ruff + mypy + pytest
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
AVG    := $(BIN)/avg
STAMP  := $(VENV)/.installed-dev
QUICK  ?=
ifeq ($(QUICK),1)
DEMO   ?= datasets/demo-quick
else
DEMO   ?= datasets/demo
endif

export OMP_NUM_THREADS ?= 1
export PIP_DISABLE_PIP_VERSION_CHECK = 1

.PHONY: demo test test-fast venv schema bench clean-demo gate

# torch first, pinned: an unpinned torch would pull a multi-GB CUDA build.
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev,hf,view,ur]'
	@touch $(STAMP)

venv: $(STAMP)

# CI runs everything, the slow end-to-end tests included (a few minutes on 2 cores), in
# TEST_WORKERS processes of one torch thread each, a test file per process at a time (so a
# file's trained fixtures are built once); TEST_WORKERS=0 runs them in this process.
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m mypy
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# While developing: skip the tests marked slow.
test-fast: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m mypy
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not slow"

schema: $(STAMP)
	$(BIN)/python -m avgcli.cli.docs

bench: $(STAMP)
	$(BIN)/python benchmarks/record_speed.py

# QUICK=1: a small first look (a few minutes); default: the paper's sizes.
# QUICK=1 works in its own folder with the camera at 128 px (4x fewer pixels per step).
ifeq ($(QUICK),1)
INIT     := --image-width 128
TAKES    := --takes 6
SCENES   := --count 40
AEPOCHS  := --epochs 15
BEST     := --members 1 --epochs 15
GEPOCHS  := --epochs 25
EVAL     := --limit 48
EPISODES := 10
else
INIT     :=
TAKES    :=
SCENES   :=
AEPOCHS  :=
BEST     :=
GEPOCHS  :=
EVAL     :=
EPISODES := 50
endif

# Two cores, two lanes: each torch job runs on one thread, so one lane runs in the background
# beside the other. $(call beside,NAME,BACKGROUND,FOREGROUND): BACKGROUND's output goes to
# $(LOGS)/NAME.log and is printed when both have finished; the step fails if either did.
LOGS := $(DEMO)/logs
REPORT := $(DEMO)/reports/demo
beside = ( $(2) ) > $(LOGS)/$(1).log 2>&1 & pid=$$!; ( $(3) ); f=$$?; \
	wait $$pid; b=$$?; cat $(LOGS)/$(1).log; test $$f -eq 0 && exit $$b || exit $$f

# The grounding network trains and validates on scenes of the randomised look (domain
# randomisation, docs/sim.md); the test scenes keep the default look, and --shift later
# measures the shifted one. The scenes are recorded on both cores first, in two halves of about
# the same length (types 5-6 have 624 training scenes each, types 1-4 324; each `avg record`
# also pays about 2 s to start), so that the grounding network, the longer of the two training
# steps, starts as early as it can.
# $(call RECORD_TRAIN,TYPES) / $(call RECORD_TEST,TYPES): those scene types' splits, in turn.
RECORD_TRAIN = for s in $(1); do $(AVG) record -d $(DEMO) --scene $$s --split train --split val \
	--driver-opt render=random $(SCENES) || exit 1; done
RECORD_TEST = for s in $(1); do $(AVG) record -d $(DEMO) --scene $$s --split test $(SCENES) \
	|| exit 1; done
AUDIO_LANE = $(AVG) record -d $(DEMO) --all $(TAKES) && \
	$(AVG) build-dataset -d $(DEMO) --only audio && \
	$(AVG) train-audio -d $(DEMO) --recipe paper --out audio-paper $(AEPOCHS) && \
	$(AVG) train-audio -d $(DEMO) --recipe best --out audio-best $(BEST) && \
	$(AVG) eval-offline -d $(DEMO) --audio-only --compare --report $(REPORT)
SCENE_LANE = $(AVG) build-dataset -d $(DEMO) --only scenes && \
	$(AVG) train-grounding -d $(DEMO) $(GEPOCHS)
EVAL_LANE = $(AVG) eval-offline -d $(DEMO) --compare --shift --report $(REPORT) $(EVAL) && \
	$(AVG) eval-offline -d $(DEMO) --grounding-only --phrasings datasets/phrasings/heldout.tsv \
	--report $(REPORT)
ONLINE_LANE = $(AVG) run-task -d $(DEMO) --scene 1 --episodes $(EPISODES) --compare --report $(REPORT) && \
	$(AVG) run-task -d $(DEMO) --scene 2 --episodes $(EPISODES) --compare --report $(REPORT)

demo: $(STAMP)
	@test -f $(DEMO)/manifest.json || $(AVG) init $(DEMO) --from datasets/paper $(INIT)
	@echo "$(DEMO)" > datasets/.default  # the default data set of every command from now on
	@mkdir -p $(LOGS)
	@echo "== record the scenes of types 1-6 (train, val: the randomised look; test: the default)"
	@$(call beside,scenes,$(call RECORD_TRAIN,5 6) && $(call RECORD_TEST,4 5 6),\
	  $(call RECORD_TRAIN,1 2 3 4) && $(call RECORD_TEST,1 2 3))
	@echo "== background: record 960 audio takes, build the audio table, train-audio (paper, best), Table I"
	@echo "== here: build the scene tables, train-grounding"
	@$(call beside,audio,$(AUDIO_LANE),$(SCENE_LANE))
	@echo "== online runs (scenes 1, 2; systems paper, no-audio, ours) in the background;"
	@echo "== Tables I and III here (the paper's system and ours on the same instructions and clips),"
	@echo "== the grounding under the shifted look (--shift), then on the held-out phrasings"
	@echo "== (datasets/phrasings/heldout.tsv, never trained on)"
	@$(call beside,online,$(ONLINE_LANE),$(EVAL_LANE))
	@echo "report: $(REPORT)/report.md"
	@echo "== the figures against their bands (a draw on another CPU lands inside; docs/results.md)"
	@if [ "$(QUICK)" = 1 ]; then echo "QUICK=1: its models are too small for the bands; not checked"; \
	else $(AVG) check-bands $(REPORT) --bands benchmarks/bands/demo.json; fi

clean-demo:
	rm -rf datasets/demo datasets/demo-quick datasets/gate*

# The quality gate (CI runs it after `make test`): the README's tour at a reduced size that
# still learns (camera at 128 px, 250 scenes per type, the default look), on a seed of its own,
# then its figures against bands set from several seeds (benchmarks/bands/gate.json; what each
# band is and how it was set: docs/results.md). 10 to 16 minutes on two cores.
GATE      ?= datasets/gate
GATE_SEED ?= 2027
GATE_OPTS ?=
GATE_REPORT = $(GATE)/reports/gate
GATE_COUNT ?= 250
GATE_SCENES = for s in 1 2 3 4 5 6; do \
	$(AVG) record -d $(GATE) --scene $$s --count $(GATE_COUNT) || exit 1; done
GATE_AUDIO = $(AVG) train-audio -d $(GATE) --recipe paper --out audio-paper && \
	$(AVG) train-audio -d $(GATE) --recipe best --out audio-best --members 1 --epochs 20
# a collapsed run fails the gate at once (no retry with another seed to hide it)
GATE_GROUNDING = $(AVG) train-grounding -d $(GATE) --epochs 15 --min-val-tra 0.8 --retries 0 \
	$(GATE_OPTS)
gate: LOGS = $(GATE)/logs
gate: $(STAMP)
	rm -rf $(GATE)
	$(AVG) init $(GATE) --from datasets/paper --seed $(GATE_SEED) --image-width 128 > /dev/null
	@mkdir -p $(GATE)/logs
	@$(call beside,gate-audio,$(AVG) record -d $(GATE) --all && \
	  $(AVG) build-dataset -d $(GATE) --only audio > /dev/null && $(GATE_AUDIO),\
	  $(GATE_SCENES) && $(AVG) build-dataset -d $(GATE) --only scenes > /dev/null && \
	  $(GATE_GROUNDING))
	$(AVG) eval-offline -d $(GATE) --compare --report $(GATE_REPORT)
	$(AVG) check-bands $(GATE_REPORT) --bands benchmarks/bands/gate.json
