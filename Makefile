# armtrack developer tasks. Every target installs the virtual environment first if needed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install test demo lint bench accuracy clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/python scripts/demo.py

lint: $(STAMP)
	$(BIN)/ruff check armtrack tests benchmarks scripts

bench: $(STAMP)
	taskset -c 0 $(BIN)/python benchmarks/bench.py

accuracy: $(STAMP)
	$(BIN)/python scripts/accuracy.py

clean:
	rm -rf out .pytest_cache build *.egg-info
