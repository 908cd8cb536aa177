# barrierflow: `make demo` and `make test` bootstrap the virtual environment themselves.
PYTHON ?= $(shell pyenv which python 2>/dev/null || command -v python3.12 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: setup test demo bench lint

LEROBOT_PLUGIN := integrations/lerobot
LEROBOT_ENV_PLUGIN := integrations/lerobot_env

$(STAMP): pyproject.toml $(LEROBOT_PLUGIN)/pyproject.toml $(LEROBOT_ENV_PLUGIN)/pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@$(BIN)/python -c 'import sys; assert sys.version_info[:2] == (3, 12), f"barrierflow needs Python 3.12, got {sys.version}"'
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m pip install --quiet -e $(LEROBOT_PLUGIN)
	$(BIN)/python -m pip install --quiet -e $(LEROBOT_ENV_PLUGIN)
	@touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/barrierflow demo

bench: $(STAMP)
	@printf '{"sampler": ' && $(BIN)/barrierflow bench sampler --json \
	  && printf ', "safety": ' && $(BIN)/barrierflow bench safety --json \
	  && printf ', "kinematics": ' && $(BIN)/barrierflow bench kinematics --json && printf '}\n'

lint: $(STAMP)
	$(BIN)/ruff check framework plugins integrations tests scripts
