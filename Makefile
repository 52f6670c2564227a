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

.PHONY: setup run test check train train-detector quantize eval eval-detector bench sim faults soak fuzz lint readme clean-venv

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

# The fast loop while working: every test not marked slow (@pytest.mark.slow: episodes, training, rendering),
# under 2 minutes on 2 cores. `make test` runs them all.
check: setup
	$(BIN)/python -m pytest -q -m "not slow" tests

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

# The detector: render the dataset (about 5 min, 300 MB under runs/, once), then the two training stages the
# shipped checkpoint came from (RGB-D; stage 2 continues stage 1 with larger SPP pools and a per-class
# heatmap loss; its recorded run stopped on a 33-minute wall budget at step 1072, used here as a step budget).
# About 1 h on 2 cores; then `make quantize` turns it into models/detector.sgm.
DETECTOR_DATA := runs/detector_data
$(DETECTOR_DATA)/manifest.json: | setup
	$(BIN)/sgnav data --detector --out $(DETECTOR_DATA) --frames 7000

train-detector: setup $(DETECTOR_DATA)/manifest.json
	$(BIN)/sgnav train --model detector --data $(DETECTOR_DATA) --channels 4 --epochs 8 --max-steps 1200 \
		--max-val-frames 320 --out runs/detector_stage1
	$(BIN)/sgnav train --model detector --data $(DETECTOR_DATA) --channels 4 --epochs 9 --max-steps 1072 \
		--max-val-frames 320 --init-from runs/detector_stage1/detector_bn.pt --lr 0.001 --spp-pools 9,17,25 \
		--focal-per-class --out checkpoints/detector

eval-detector: setup $(DETECTOR_DATA)/manifest.json
	$(BIN)/sgnav eval --detector --json runs/eval_detector.json

# bench runtime times the range detector too (sim LiDAR sweeps of students03's busiest step); the recording
# carries the head LiDAR's sweeps (--lidar) for the camera + LiDAR budget run
bench: setup
	$(BIN)/sgnav bench bridge --json runs/bench_bridge.json
	$(BIN)/sgnav bench gvo --json runs/bench_gvo.json
	$(BIN)/sgnav bench predictors --json runs/bench_predictors.json
	$(BIN)/sgnav bench runtime --json runs/bench_runtime.json
	$(BIN)/sgnav bench runtime --detector --json runs/bench_runtime_detector.json
	$(BIN)/sgnav bench budget --cores 2 --fps 30 --minutes 10 --json runs/bench_budget.json
	$(BIN)/sgnav sim --scenario students03_00 --record runs/rec_students03 --camera-hz 30 --duration 20 --lidar
	$(BIN)/sgnav bench budget --cores 2 --fps 30 --minutes 10 --replay runs/rec_students03 --perception detector \
		--json runs/bench_budget_detector.json
	$(BIN)/sgnav bench budget --cores 2 --fps 30 --minutes 5 --replay runs/rec_students03 --perception sensors \
		--json runs/bench_budget_sensors.json

# MuJoCo: gait tracking bench, the 5-scene x 10-episode suite (edge-run's pipeline, SG-LSTM) on the robot's
# own senses (camera + LiDAR) with ground truth (an oracle) beside it, then each sensor alone. Episodes run
# in SIM_WORKERS local processes (results per episode as a serial run's while the overrun policy never acted).
SIM_WORKERS ?= 2
EDGE_SUITE_EPISODES ?= 2
sim: setup
	$(BIN)/sgnav sim --bench gait --json runs/sim_gait.json
	$(BIN)/sgnav sim --suite --perception truth,sensors --episodes-per-scene 10 --workers $(SIM_WORKERS) \
		--json runs/sim_suite.json
	$(BIN)/sgnav sim --suite --perception detector,lidar --episodes-per-scene $(EDGE_SUITE_EPISODES) \
		--workers $(SIM_WORKERS) --json runs/sim_edge_suite.json

# Fault injection (not in `make test`): the suite once per fault class, fuzzing, a simulated-hour soak.
# FAULT_EPISODES crossings per scene per fault class (the full 10 takes hours on a 2-core board).
FAULT_EPISODES ?= 1
SOAK_MINUTES ?= 60
faults: setup
	$(BIN)/sgnav sim --suite --faults all --episodes-per-scene $(FAULT_EPISODES) --workers $(SIM_WORKERS) \
		--json runs/sim_faults.json
	$(BIN)/sgnav bench fuzz --json runs/bench_fuzz.json

soak: setup
	$(BIN)/sgnav sim --soak $(SOAK_MINUTES) --json runs/sim_soak.json

fuzz: setup
	$(BIN)/sgnav bench fuzz --json runs/bench_fuzz.json

# results/RESULTS.md, written whole (the quick commands rerun, the long runs read from their runs/*.json),
# and the headline block of README.md
readme: setup
	$(BIN)/python -m training.readme_tables --models $(EVAL_MODELS)

lint: setup
	$(BIN)/ruff check edge firmware_bridge training quantize sim tests

clean-venv:
	rm -rf $(VENV)
