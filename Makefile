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

.PHONY: setup run test train quantize eval bench sim lint clean-venv

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[train,sim,dev]'
	@touch $(STAMP)

setup: $(STAMP)

# The main job (see README). Until edge-run lands it is the evaluation table.
run: setup
	$(BIN)/sgnav eval --protocol standard --models static,cv,linear
	$(BIN)/sgnav eval --protocol paper --models static,cv,linear
	$(BIN)/sgnav groups

test: setup
	$(BIN)/python -m pytest -q tests

eval: setup
	$(BIN)/sgnav eval --protocol standard --models static,cv,linear --json runs/eval_standard.json
	$(BIN)/sgnav eval --protocol paper --models static,cv,linear --json runs/eval_paper.json
	$(BIN)/sgnav groups --json runs/groups.json

lint: setup
	$(BIN)/ruff check edge firmware_bridge training quantize sim tests

clean-venv:
	rm -rf $(VENV)
