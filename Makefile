# Every target works on a fresh clone with only Python 3.11 and make.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install test demo bench lint clean

install: $(STAMP)

# torch is pinned exactly: on these machines 2.13.0 is a CPU build on disk, an unpinned
# torch would pull a multi-GB CUDA build.
$(STAMP): setup.cfg pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 tests

demo: $(STAMP)
	$(BIN)/satgraph-demo --out demo_output

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_env.py

lint: $(STAMP)
	$(BIN)/ruff check sb3_satgraph tests benchmarks
	$(BIN)/ruff format --check sb3_satgraph tests benchmarks

clean:
	rm -rf $(VENV) build *.egg-info demo_output
