# prefmorl: every target does its own set-up; `make demo` and `make test` are all a newcomer needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
EXTRAS := dev,ray,sb3,mo,minigrid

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
DEMO := runs/demo

# The paper's point in a few minutes: pmorl (3 objectives) and dqn at the full budget, side by side
# on two cores (sweeps/demo.toml), their comparison and Figure 3(a). Run again, it skips both runs.
demo: install
	$(BIN)/prefmorl sweep sweeps/demo.toml --runs-dir $(DEMO) --workers 2
	$(BIN)/prefmorl compare --runs-dir $(DEMO) --sweep sweeps/demo.toml
	$(BIN)/prefmorl plot fig3a --runs-dir $(DEMO) --sweep sweeps/demo.toml --out $(DEMO)/figures/fig3a.png

# The paper's Figure 3 at the default budget: every run of sweeps/fig3.toml, $(JOBS) at a time
# (finished runs are skipped, interrupted ones resume); then the comparison and the figures.
reproduce: install
	$(BIN)/prefmorl sweep sweeps/fig3.toml --runs-dir runs --workers $(JOBS)
	mkdir -p runs/figures
	$(BIN)/prefmorl compare --runs-dir runs --sweep sweeps/fig3.toml --format markdown > runs/figures/.compare.md
	mv runs/figures/.compare.md runs/figures/compare.md
	cat runs/figures/compare.md
	$(BIN)/prefmorl plot all --runs-dir runs --sweep sweeps/fig3.toml

# Beyond the paper: the best-fixed weighting (25 fixed weightings x 3 seeds, chosen on validation
# episodes) and the ablations, then the comparison of every method and the ablation figure.
baselines: install
	$(BIN)/prefmorl sweep sweeps/best-fixed.toml --runs-dir runs --workers $(JOBS)
	$(BIN)/prefmorl sweep sweeps/ablations.toml --runs-dir runs --workers $(JOBS)
	mkdir -p runs/figures
	$(BIN)/prefmorl compare --runs-dir runs --sweep sweeps/fig3.toml --sweep sweeps/best-fixed.toml \
		--sweep sweeps/ablations.toml --format markdown > runs/figures/.baselines.md
	mv runs/figures/.baselines.md runs/figures/baselines.md
	cat runs/figures/baselines.md
	$(BIN)/prefmorl plot ablations --runs-dir runs --sweep sweeps/ablations.toml

bench: install
	$(BIN)/prefmorl bench env
	$(BIN)/prefmorl bench train
	# How large the products' share could be if only the learning steps took time.
	$(BIN)/python experiments/products_bound.py

lint: install
	$(BIN)/ruff check prefmorl_cli tests experiments
	$(BIN)/ruff format --check prefmorl_cli tests experiments
