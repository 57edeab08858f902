# armtrack developer tasks. Every target installs the virtual environment first if needed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install test demo lint bench bench-memory accuracy accuracy-seeds accuracy-real score-trial clean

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

# ~10 min, not part of `bench`: a generated 24-hour recording tracked with bounded memory
# (peak RSS, time) and the two-core speed-up of `armtrack batch` (see docs/batch.md)
bench-memory: $(STAMP)
	$(BIN)/python benchmarks/bench_memory.py

accuracy: $(STAMP)
	$(BIN)/python scripts/accuracy.py

# ~35 min: filter against smoother over five draws of the sensor errors per scenario
accuracy-seeds: $(STAMP)
	$(BIN)/python scripts/accuracy.py --seeds 5

accuracy-real: $(STAMP)
	$(BIN)/python scripts/accuracy_real.py

# any converted trial of the real-arm-dot session, scored as accuracy-real scores 11 and 13:
# make score-trial TRIAL=../shared/real-arm-dot/converted/13_shoulderFlexion
# (both read the session from ../shared/real-arm-dot; elsewhere add REAL=/path/to/real-arm-dot)
score-trial: $(STAMP)
	$(BIN)/python scripts/score_trial.py $(TRIAL)

clean:
	rm -rf out .pytest_cache build *.egg-info
