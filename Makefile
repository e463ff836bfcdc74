# Two commands set everything up on a fresh machine:
#   make test   create .venv when missing, install in the right order, run the test suite
#   make demo   the end-to-end job on the embedded synthetic data (nuScenes layout;
#               make demo DATASET=kitti: the SemanticKITTI layout and its demo config;
#               make demo DATASET=occ3d: the Occ3D-nuScenes layout, work_dirs/demo_occ3d)
# A second run with nothing changed installs nothing (the stamp file below).

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.spot_occ_installed
# Override on a GPU cluster, e.g. TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu124"
TORCH_SPEC ?= torch==2.13.0
# mmcv compiles its ops with this many parallel jobs
MAX_JOBS ?= $(shell nproc)
# make demo DATASET=kitti: configs/spot_occ_kitti_demo.py into work_dirs/demo_kitti
# make demo DATASET=occ3d: configs/spot_occ_occ3d_demo.py into work_dirs/demo_occ3d
DATASET ?= nuscenes

.PHONY: install test demo lint format clean-venv

install: $(STAMP)

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): requirements.txt requirements/build.txt requirements/no-deps.txt setup.py | $(BIN)/python
	$(BIN)/pip install $(TORCH_SPEC)
	$(BIN)/pip install -r requirements/build.txt
	$(BIN)/pip install -r requirements.txt
	MAX_JOBS=$(MAX_JOBS) $(BIN)/pip install --no-build-isolation --no-deps -r requirements/no-deps.txt
	$(BIN)/pip install --no-build-isolation --no-deps -e .
	$(BIN)/python -c "import projects.spot_occ, mmcv.ops, mmdet3d, spconv.pytorch; print('spot_occ environment ready')"
	touch $@

test: $(STAMP)
	$(BIN)/python -m pytest tests

lint: $(STAMP)
	$(BIN)/flake8 projects tools tests configs
	$(BIN)/isort --check-only --diff projects tools tests configs
	$(BIN)/yapf --diff --recursive projects tools tests configs

format: $(STAMP)
	$(BIN)/isort projects tools tests configs
	$(BIN)/yapf --in-place --recursive projects tools tests configs

demo: $(STAMP)
	DATASET=$(DATASET) bash tools/demo.sh

clean-venv:
	rm -rf $(VENV)
