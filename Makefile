# Two commands for a fresh clone: `make demo` runs the main demo, `make test` runs the tests.
# Each bootstraps .venv and installs the project into it the first time.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench scenarios lint clean golden

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/fleet up scenarios/diamond.toml

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/lockstep.py

# Re-record tests/golden/*.mcap after an intended behaviour change (then commit them).
golden: $(STAMP)
	$(BIN)/python -m replay.golden

lint: $(STAMP)
	$(BIN)/python -m pip install --quiet 'ruff==0.17.7' && $(BIN)/ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache
