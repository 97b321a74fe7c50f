# Every target works on a fresh clone with only Python 3.11 and make.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install test demo bench lint results pretrained notebooks clean

install: $(STAMP)

# torch is pinned exactly: on these machines 2.13.0 is a CPU build on disk, an unpinned
# torch would pull a multi-GB CUDA build.
$(STAMP): setup.cfg setup.py pyproject.toml sb3_satgraph/policies/_native.c sb3_satgraph/world/_kernels.c
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The notebooks run in quick mode (2 short episodes) in a scratch folder of their own.
# GLIBC_TUNABLES: the allocator settings the commands restart themselves with
# (sb3_satgraph/cli/__init__.py), set up front so that no command in a test restarts.
test: $(STAMP)
	GLIBC_TUNABLES=$$($(BIN)/python -c "from sb3_satgraph.cli import ALLOCATOR_TUNABLES as t; print(t)") \
	SATGRAPH_QUICK=1 SATGRAPH_QUICK_DIR=$$(mktemp -d) $(BIN)/python -m pytest -n 2 tests --nbmake notebooks

demo: $(STAMP)
	$(BIN)/satgraph-demo --out demo_output

# Every experiment of thesis chapter 5 -> results/, docs/figures/, docs/results.md (long).
results: $(STAMP)
	$(BIN)/python scripts/make_results.py

# Train (or resume) the shipped models into sb3_satgraph/models/ (hours).
pretrained: $(STAMP)
	scripts/train_all_pretrained.sh

notebooks: $(STAMP)
	$(BIN)/python scripts/make_notebooks.py

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_env.py
	$(BIN)/python benchmarks/bench_dsse.py
	$(BIN)/python benchmarks/bench_policy.py
	$(BIN)/python benchmarks/bench_batched_training.py
	$(BIN)/python benchmarks/bench_cores.py
	$(BIN)/python benchmarks/bench_baselines.py
	$(BIN)/python benchmarks/bench_planners.py --episodes 5
	$(BIN)/python benchmarks/bench_eval.py

lint: $(STAMP)
	$(BIN)/ruff check sb3_satgraph tests benchmarks scripts experiments
	$(BIN)/ruff format --check sb3_satgraph tests benchmarks scripts experiments

clean:
	rm -rf $(VENV) build *.egg-info demo_output sb3_satgraph/policies/_native*.so sb3_satgraph/world/_kernels*.so
