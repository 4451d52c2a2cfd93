# prefmorl: every target does its own set-up; `make demo` and `make test` are all a newcomer needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
EXTRAS := dev,ray,sb3,mo,minigrid,tensorboard

.PHONY: install test test-all demo reproduce baselines bench lint

install: $(STAMP)

# Re-runs only when pyproject.toml changes, so a second `make install` is instant.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch is pinned to the CPU wheel first, so that no resolver ever pulls a multi-GB CUDA build.
	$(BIN)/python -m pip install --quiet torch==2.13.0
	# The optional engines and interop libraries too: their tests run in CI.
	$(BIN)/python -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $(STAMP)

# One test process per core (pytest-xdist); the two Ray tests share one, so one Ray cluster runs at a time.
test: install
	$(BIN)/python -m pytest -n auto --dist loadgroup

test-all: install
	$(BIN)/python -m pytest -n auto --dist loadgroup -m ''

JOBS ?= $(shell nproc)
# Where the targets read and write; tests/test_makefile.py points them at tiny sweeps and a
# throw-away folder, so that every target a user is told to run is run by the test suite.
RUNS ?= runs
FIGURES ?= $(RUNS)/figures
DEMO ?= runs/demo
DEMO_SWEEP ?= sweeps/demo.toml
FIG3_SWEEP ?= sweeps/fig3.toml
BEST_FIXED_SWEEP ?= sweeps/best-fixed.toml
ABLATIONS_SWEEP ?= sweeps/ablations.toml
# Env steps of each benchmark (empty: the benchmarks' own defaults).
BENCH_STEPS ?=
BOUND_STEPS ?=

# The paper's point in a few minutes: pmorl (3 objectives) and dqn at the full budget, side by side
# on two cores (sweeps/demo.toml), their comparison and Figure 3(a). Run again, it skips both runs.
demo: install
	$(BIN)/prefmorl sweep $(DEMO_SWEEP) --runs-dir $(DEMO) --workers 2
	$(BIN)/prefmorl compare --runs-dir $(DEMO) --sweep $(DEMO_SWEEP)
	$(BIN)/prefmorl plot fig3a --runs-dir $(DEMO) --sweep $(DEMO_SWEEP) --out $(DEMO)/figures/fig3a.png

# The paper's Figure 3 at the default budget: every run of sweeps/fig3.toml, $(JOBS) at a time
# (finished runs are skipped, interrupted ones resume); then the comparison and the figures.
reproduce: install
	$(BIN)/prefmorl sweep $(FIG3_SWEEP) --runs-dir $(RUNS) --workers $(JOBS)
	mkdir -p $(FIGURES)
	$(BIN)/prefmorl compare --runs-dir $(RUNS) --sweep $(FIG3_SWEEP) --format markdown > $(FIGURES)/.compare.md
	mv $(FIGURES)/.compare.md $(FIGURES)/compare.md
	cat $(FIGURES)/compare.md
	$(BIN)/prefmorl plot all --runs-dir $(RUNS) --sweep $(FIG3_SWEEP)

# Beyond the paper: the best-fixed weighting (25 fixed weightings x 3 seeds, chosen on validation
# episodes) and the ablations, then the comparison of every method and the ablation figure.
baselines: install
	$(BIN)/prefmorl sweep $(BEST_FIXED_SWEEP) --runs-dir $(RUNS) --workers $(JOBS)
	$(BIN)/prefmorl sweep $(ABLATIONS_SWEEP) --runs-dir $(RUNS) --workers $(JOBS)
	mkdir -p $(FIGURES)
	$(BIN)/prefmorl compare --runs-dir $(RUNS) --sweep $(FIG3_SWEEP) --sweep $(BEST_FIXED_SWEEP) \
		--sweep $(ABLATIONS_SWEEP) --format markdown > $(FIGURES)/.baselines.md
	mv $(FIGURES)/.baselines.md $(FIGURES)/baselines.md
	cat $(FIGURES)/baselines.md
	$(BIN)/prefmorl plot ablations --runs-dir $(RUNS) --sweep $(ABLATIONS_SWEEP)

bench: install
	$(BIN)/prefmorl bench env $(if $(BENCH_STEPS),--steps $(BENCH_STEPS))
	$(BIN)/prefmorl bench train $(if $(BENCH_STEPS),--steps $(BENCH_STEPS))
	# How large the products' share could be if only the learning steps took time.
	$(BIN)/python experiments/products_bound.py $(BOUND_STEPS)

lint: install
	$(BIN)/ruff check prefmorl_cli tests experiments
	$(BIN)/ruff format --check prefmorl_cli tests experiments
