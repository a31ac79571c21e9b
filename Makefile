# Two commands for a fresh clone: `make demo` runs the main demo, `make test` runs the tests.
# Each bootstraps .venv and installs the project into it the first time.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench scenarios lint clean golden viewer docs

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The browser test's viewer: Debian's chromium and the pinned npm packages of viewer/ (see viewer/install.sh).
VIEWER := viewer/node_modules/.installed
$(VIEWER): viewer/package.json viewer/package-lock.json viewer/install.sh
	bash viewer/install.sh

viewer: $(VIEWER)

demo: $(STAMP)
	$(BIN)/fleet up scenarios/diamond.toml

# Three pytest workers, each test file on one worker (module fixtures are not set up twice). That part
# keeps both cores busy (lockstep fleets run as fast as they can, and every process's start-up is CPU).
# The tests marked quiet (realtime runs whose timing is what they check: the per-robot bridges, the
# fleets across network namespaces, agent restarts) run three at a time: they mostly wait on the 10 Hz
# clock. tests/suite.sh runs them beside the rest at a higher priority where it may raise one (root),
# else after the rest. JOBS=1 runs everything in one process.
#
# The suite starts many hundreds of Python processes. Where PYTHONDONTWRITEBYTECODE is set (container
# images often set it), none of them could cache its bytecode: each compiled every module it imports from
# source, a third of an agent's start-up and 2 s of CPU per 4-robot fleet. So the tree is compiled first,
# and the test run writes bytecode as Python does by default.
JOBS ?= 3
PYTEST := PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest
test: $(STAMP) $(VIEWER)
	$(BIN)/python -m compileall -q -j 0 -x '/(\.venv|\.git|viewer|runs)/' .
ifeq ($(JOBS),1)
	$(PYTEST) -q
else
	PYTHONDONTWRITEBYTECODE= bash tests/suite.sh $(BIN)/python $(JOBS)
endif

bench: $(STAMP)
	$(BIN)/python benchmarks/table.py

# Regenerate the generated references (a test fails when any is out of date): docs/SCENARIO.md from the
# config Structs, docs/CLI.md from the argument parser, docs/PROTOCOL.md from the keys and messages.
docs: $(STAMP)
	$(BIN)/python -m schemas.reference
	$(BIN)/python -m fleet.clidoc
	$(BIN)/python -m schemas.protocol_doc

# Re-record tests/golden/*.mcap after an intended behaviour change (then commit them).
golden: $(STAMP)
	$(BIN)/python -m replay.golden

lint: $(STAMP)
	$(BIN)/python -m pip install --quiet 'ruff==0.17.7' && $(BIN)/ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache viewer/node_modules
