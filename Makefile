# The verbs users type. Every target sets itself up first (a .venv with the
# package installed editable and all its extras).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
# One BLAS/OpenMP thread per process unless a target says otherwise: on a
# shared 2-core board spin-waiting pools hurt more than they help.
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1
export MUJOCO_GL ?= egl

.PHONY: setup run test train quantize eval bench sim faults soak fuzz lint readme clean-venv

LEARNED := lstm,o-lstm,s-lstm,sg-lstm
# learned models join the tables once their checkpoints exist (make train)
CLASSICAL := static,cv,linear
ALL_MODELS := $(CLASSICAL),$(LEARNED)
EVAL_MODELS := $(if $(wildcard checkpoints/standard/sg-lstm_eth.pt),$(ALL_MODELS),$(CLASSICAL))

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[train,sim,dev]'
	@touch $(STAMP)

setup: $(STAMP)

# The main job (see README): edge-run on the embedded default scenario, a dense real crowd crossing
# with groups (students03_00: the univ scene, up to ~50 people in range, ~15 groups), for a fixed
# simulated duration; prints success, collisions, group splits, per-stage p99, misses, the run folder.
RUN_SCENARIO ?= students03_00
RUN_SECONDS  ?= 35
run: setup
	$(BIN)/edge-run --sim $(RUN_SCENARIO) --duration $(RUN_SECONDS)

test: setup
	$(BIN)/python -m pytest -q tests

eval: setup
	$(BIN)/sgnav eval --protocol standard --models $(EVAL_MODELS) --json runs/eval_standard.json
	$(BIN)/sgnav eval --protocol paper --models $(EVAL_MODELS) --json runs/eval_paper.json
	$(BIN)/sgnav groups --json runs/groups.json

# int8 edge model files in models/ from the float checkpoints (bit-identical on rerun), plus the parity report
quantize: setup
	$(BIN)/sgnav quantize --models all --splits all --protocols all --json runs/quantize.json
	$(BIN)/sgnav quantize parity --json runs/parity.json
	$(if $(wildcard checkpoints/detector/detector.pt),$(BIN)/sgnav quantize --detector --json runs/quantize_detector.json,@echo "no detector checkpoint (checkpoints/detector/detector.pt): models/detector.sgm not rebuilt")

# Every learned model on every split for both protocols, two runs side by side.
train: setup
	$(BIN)/sgnav train --model all --split all --protocol all --jobs 2 --json runs/train_summary.json

bench: setup
	$(BIN)/sgnav bench bridge --json runs/bench_bridge.json
	$(BIN)/sgnav bench gvo --json runs/bench_gvo.json
	$(BIN)/sgnav bench predictors --json runs/bench_predictors.json
	$(BIN)/sgnav bench runtime --json runs/bench_runtime.json

# MuJoCo: gait tracking bench, then the 5-scene x 10-episode closed-loop suite
sim: setup
	$(BIN)/sgnav sim --bench gait --json runs/sim_gait.json
	$(BIN)/sgnav sim --suite --json runs/sim_suite.json

# Fault injection (not in `make test`): the suite once per fault class, fuzzing, a simulated-hour soak.
# FAULT_EPISODES crossings per scene per fault class (the full 10 takes hours on a 2-core board).
FAULT_EPISODES ?= 2
SOAK_MINUTES ?= 60
faults: setup
	$(BIN)/sgnav sim --suite --faults all --episodes-per-scene $(FAULT_EPISODES) --json runs/sim_faults.json
	$(BIN)/sgnav bench fuzz --json runs/bench_fuzz.json

soak: setup
	$(BIN)/sgnav sim --soak $(SOAK_MINUTES) --json runs/sim_soak.json

fuzz: setup
	$(BIN)/sgnav bench fuzz --json runs/bench_fuzz.json

readme: setup
	$(BIN)/python -m training.readme_tables --models $(EVAL_MODELS)

lint: setup
	$(BIN)/ruff check edge firmware_bridge training quantize sim tests

clean-venv:
	rm -rf $(VENV)
