# The two commands of README: `make demo` and `make test`. Both create .venv/ when it is
# missing (or older than pyproject.toml), fetch and verify the mask model, and reuse both.
# `make demo` needs no PyTorch: the plain install (the packaged embedder runs on
# onnxruntime). `make test` adds the clip extra (PyTorch CPU, transformers) for the CLIP
# tests and the checks against the PyTorch models; its stamp follows the plain one, so a
# test after a demo adds the extra and a demo after a test finds everything in place.
VENV       := .venv
PY         := $(VENV)/bin/python
STAMP      := $(VENV)/.installed
CLIP_STAMP := $(VENV)/.installed-clip
PYTHON     ?= python3

.PHONY: demo test lint models clean-venv bench browser

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

$(CLIP_STAMP): $(STAMP)
	# CPU build of PyTorch first: a plain range would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev,clip]'
	@touch $(CLIP_STAMP)

models: $(STAMP)
	@if [ -f src/re0/models.py ]; then $(PY) -m re0.models fetch; fi

demo: models
	$(VENV)/bin/re0 demo

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks
	$(VENV)/bin/mypy src

# The browser test of `re0 view` drives Debian's chromium (Playwright, no browser
# download). Installing it needs root (or password-less sudo); without either the test
# skips and says why.
browser:
	@if [ -x /usr/bin/chromium ]; then :; \
	elif ! command -v apt-get >/dev/null; then \
	  echo "make: no /usr/bin/chromium and no apt-get: the re0 view browser test will skip"; \
	elif [ "$$(id -u)" = 0 ]; then \
	  export DEBIAN_FRONTEND=noninteractive; \
	  apt-get install -y -q chromium || { apt-get update -q && apt-get install -y -q chromium; }; \
	elif sudo -n true 2>/dev/null; then \
	  sudo apt-get install -y -q chromium || { sudo apt-get update -q && sudo apt-get install -y -q chromium; }; \
	else \
	  echo "make: /usr/bin/chromium missing and no root: the re0 view browser test will skip" \
	       "(sudo apt-get install chromium)"; \
	fi

test: models $(CLIP_STAMP) lint browser
	$(VENV)/bin/pytest -q -n 2 tests

bench: $(STAMP)
	$(PY) benchmarks/bench_lift.py

clean-venv:
	rm -rf $(VENV)
