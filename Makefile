# Every target installs what it needs into .venv on first use.
# constraints.txt pins the versions the results were produced with (pip freeze,
# Python 3.12, jax 0.11.2); delete it to resolve the newest versions
# pyproject.toml allows.
#
# Python 3.12 is preferred: jax >= 0.11 needs it, and jaxlib 0.11 fixed an XLA
# CPU bug that ran every FFT preceded by another op on one thread
# (openxla/xla#46345): MDP-2 steps ~25% faster here. Without a 3.12 the
# install falls back to python3 with constraints-py311.txt (jax 0.10.2).
# Choose another interpreter with `make PY=/path/to/python ...`.
PYENV_DIR := $(shell pyenv root 2>/dev/null || echo "$(HOME)/.pyenv")
ifeq ($(origin PY),undefined)
PY := $(shell for p in python3 python3.12 $(PYENV_DIR)/versions/3.12*/bin/python3.12; do \
	  if "$$p" -c 'import sys; sys.exit(sys.version_info[:2] < (3, 12))' >/dev/null 2>&1; then echo "$$p"; exit 0; fi; \
	done; echo python3)
endif
CONSTRAINTS := $(shell "$(PY)" -c 'import sys; print("constraints.txt" if sys.version_info[:2] >= (3, 12) else "constraints-py311.txt")')
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test test-slow test-all bench quick sweep notebooks notebooks-small clean

$(STAMP): pyproject.toml constraints.txt constraints-py311.txt
	"$(PY)" -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c $(CONSTRAINTS) -e ".[dev,notebooks]"
	touch $(STAMP)

install: $(STAMP)

# The suite CI runs (fresh clones here, 2 cores, 2026-12-22: 363 s and 749 s in two runs; 2026-12-25: 562 s, idle; the target is 10 minutes;
# --dist loadfile builds each module's fixtures once). `test-slow` adds the
# tests marked slow: each notebook executed in small mode, two-process sweeps
# killed and resumed, PPO and SAC on gymnax's Pendulum-v1 (about 10 more minutes).
test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadfile -m "not slow" tests

# The slow tier runs examples/ too: rejax's (the examples extra, installed here once); SB3's where a CPU torch
# and stable-baselines3 are installed (README), PureJaxRL's with PUREJAXRL=<checkout>; each skips saying how.
EXAMPLES_STAMP := $(VENV)/.examples-installed
$(EXAMPLES_STAMP): $(STAMP)
	$(BIN)/pip install -q -c $(CONSTRAINTS) -e ".[examples]"
	touch $(EXAMPLES_STAMP)

test-slow: $(EXAMPLES_STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadfile -m slow tests

test-all: $(EXAMPLES_STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadfile tests

bench: $(STAMP)
	$(BIN)/python -m experiments.bench --json results/bench.json

# into runs/quick (the quick preset's default --out; ignored by git)
quick: $(STAMP)
	$(BIN)/python -m experiments.sweep --preset quick

# executes the notebooks at their real settings (brief training cells, then the committed
# study policies under results/*/policies) and saves them with their outputs and figures;
# about 7 minutes on this project's 2-core CPU (2026-12-22). notebooks-small checks the code path with
# tiny budgets and saves nothing (what the slow tests run).
notebooks: $(STAMP)
	$(BIN)/python -m experiments.tools.run_notebooks --inplace

notebooks-small: $(STAMP)
	$(BIN)/python -m experiments.tools.run_notebooks --small

clean:
	rm -rf $(VENV) .pytest_cache
