# rlcr: two commands do all set-up on a fresh machine.
#   make demo   creates .venv, installs rlcr, runs the paper's 4-vehicle scenario, writes results/
#   make test   creates .venv, installs rlcr with its test extra, runs the whole test suite
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test clean-venv

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; rlcr needs Python 3.11" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)

# Reinstall only when the project metadata changes; the package itself is installed editable.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	@touch $@

demo: $(STAMP)
	$(BIN)/rlcr demo --out results/paper-4v

test: $(STAMP)
	$(BIN)/python -m pytest -q

clean-venv:
	rm -rf $(VENV)
