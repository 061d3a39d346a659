# calibration — run `make help` for the targets.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# torch is installed first; TORCH='torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126'
# (or any pip spec) picks another build, e.g. CUDA for GPU users.
TORCH  ?= torch==2.13.0
DATA_SOURCE ?= https://raw.githubusercontent.com/abduallahmohamed/Social-STGCNN/master/datasets/raw
DATA_DIR := $(or $(CALIBRATION_DATA),data/eth_ucy)
# Extra Hydra overrides for train / evaluate, e.g. ARGS='model=vlstm loss=cdf data=eth'
ARGS   ?=
MLFLOW_TRACKING_URI ?= sqlite:///runs/mlflow.db
export MLFLOW_TRACKING_URI
export CALIBRATION_DATA := $(DATA_DIR)

.DEFAULT_GOAL := help
.PHONY: help setup test test-slow test-cluster data train evaluate reproduce ui bench lint format clean

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F ':.*## ' '{printf "  %-10s %s\n", $$1, $$2}'

$(VENV)/.installed: pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -e ".[dev]"
	@touch $@

setup: $(VENV)/.installed ## create .venv and install the project (TORCH=<spec> for another torch)

data: $(VENV)/.installed ## fetch ETH/UCY into data/eth_ucy from DATA_SOURCE (URL or folder), verify SHA-256
	$(BIN)/python -m calibration.data.download --source "$(DATA_SOURCE)" --dest data/eth_ucy

$(DATA_DIR)/SHA256SUMS:
	@$(MAKE) --no-print-directory data

test: $(VENV)/.installed ## fast test tier on synthetic data (+ real-data checks when CALIBRATION_DATA is there)
	$(BIN)/python -m pytest -q

test-slow: $(VENV)/.installed ## slow end-to-end tier
	$(BIN)/python -m pytest -q -m slow

test-cluster: $(VENV)/.installed ## cluster tier: one-node SLURM + MLflow server (root; installs slurm-wlm)
	$(BIN)/python -m pytest -q -m cluster tests/cluster

train: $(VENV)/.installed $(DATA_DIR)/SHA256SUMS ## train one model: make train ARGS='model=vlstm loss=cdf data=zara'
	$(BIN)/python -m calibration.train $(ARGS)

evaluate: $(VENV)/.installed ## score a checkpoint: make evaluate ARGS='ckpt=runs/checkpoints/<run>/best.ckpt'
	$(BIN)/python -m calibration.evaluate $(ARGS)

reproduce: $(VENV)/.installed $(DATA_DIR)/SHA256SUMS ## the paper's study (tables II–IV, appendix) + report; ARGS='profile=paper -v'
	$(BIN)/python -m calibration.reproduce $(ARGS)

ui: $(VENV)/.installed ## MLflow UI on the same store (http://127.0.0.1:5000)
	$(BIN)/mlflow ui --backend-store-uri "$(MLFLOW_TRACKING_URI)" --port 5000

bench: $(VENV)/.installed ## speed and memory benchmarks (print tables)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: $(VENV)/.installed ## ruff check + format check
	$(BIN)/ruff check calibration tests benchmarks
	$(BIN)/ruff format --check calibration tests benchmarks

format: $(VENV)/.installed ## ruff format + autofix
	$(BIN)/ruff format calibration tests benchmarks
	$(BIN)/ruff check --fix calibration tests benchmarks

clean: ## remove runs, reports, caches (keeps .venv and data)
	rm -rf runs reports .pytest_cache .ruff_cache lightning_logs outputs multirun
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
