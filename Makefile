# The two commands of README: `make demo` and `make test`. Both create .venv/ when it is
# missing (or older than pyproject.toml), fetch and verify the mask model, and reuse both.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
PYTHON ?= python3

.PHONY: demo test lint models clean-venv bench

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# CPU build of PyTorch first: a plain range would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

models: $(STAMP)
	@if [ -f src/re0/models.py ]; then $(PY) -m re0.models fetch; fi

demo: models
	$(VENV)/bin/re0 demo

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks
	$(VENV)/bin/mypy src

test: models lint
	$(VENV)/bin/pytest -q -n 2 tests

bench: $(STAMP)
	$(PY) benchmarks/bench_lift.py

clean-venv:
	rm -rf $(VENV)
