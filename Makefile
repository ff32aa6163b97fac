# Every target installs what it needs into .venv on first use.
# constraints.txt pins the versions the results were produced with (pip freeze);
# delete it to resolve the newest versions pyproject.toml allows.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test bench quick sweep notebooks clean

$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c constraints.txt -e ".[dev,notebooks]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 tests

bench: $(STAMP)
	$(BIN)/python -m experiments.bench --json results/bench.json

quick: $(STAMP)
	$(BIN)/python -m experiments.sweep --preset quick

notebooks: $(STAMP)
	TEMPORL_SMALL=1 $(BIN)/python -m experiments.run_notebooks

clean:
	rm -rf $(VENV) .pytest_cache
