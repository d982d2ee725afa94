# The two commands of the README: `make run` (the default recipe) and `make test` (the suite).
# Each creates the project's virtual environment (.venv) on first use and reinstalls the project
# into it whenever pyproject.toml changes.
PYTHON ?= python3
VENV   ?= .venv
STAMP  := $(VENV)/.installed

.PHONY: run test bench lint

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	# torch is bounded (<2.14) in pyproject.toml: pip takes the CPU wheel on this machine's disk.
	$(VENV)/bin/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	WANDB_SILENT=true $(VENV)/bin/brl run $(ARGS)

# The suite runs on the machine's cores (at most 4 worker processes, pytest-xdist); `make test XDIST=`
# runs it in this process alone. PYTEST_ARGS passes more options or paths to pytest.
XDIST ?= -n auto --maxprocesses=4 --dist worksteal

test: $(STAMP)
	$(VENV)/bin/python -m pytest $(XDIST) $(PYTEST_ARGS)

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/bench_value_iteration.py
	$(VENV)/bin/python benchmarks/bench_env.py
	$(VENV)/bin/python benchmarks/bench_agents.py

lint: $(STAMP)
	$(VENV)/bin/ruff check brl_torchrl envs recipes tests benchmarks
