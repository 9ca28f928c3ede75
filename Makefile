# The two set-up commands of the README: `make run` and `make test`.
VENV     ?= .venv
PY       := $(VENV)/bin/python
# setuptools notes every editable install made through an import hook (ours: the rooms map onto
# flotilla.*) with a warning about same-named folders, which this layout does not have
PIP      := PYTHONWARNINGS="ignore:Editable installation" PIP_DISABLE_PIP_VERSION_CHECK=1 \
            $(PY) -m pip install --quiet
RUN_STAMP  := $(VENV)/.installed-run
TEST_STAMP := $(VENV)/.installed-test
SCENARIO ?= launch/scenarios/paper.toml
OUT      ?= runs/paper
# The rooms at the repository's root are the packages flotilla.agents, flotilla.common, ...
ROOMS    := agents common launch leader observer
# mypy finds packages on disk, not through an editable install's import hook: it reads the
# rooms through a tree of links named as they are imported (flotilla/<room> -> <room>)
TYPECHECK := build/typecheck
SHELL    := /bin/bash

.PHONY: run test lint typecheck contracts docs pytest bench clean

$(PY):
	python3 -m venv $(VENV)

# what running needs, and nothing else: a first `make run` installs no test tools
$(RUN_STAMP): $(PY) pyproject.toml
	$(PIP) -e .
	touch $@

# the test tools; the network lab's fixed delay (netfilterqueue) only where it can build
$(TEST_STAMP): $(RUN_STAMP)
	$(PIP) -e '.[test,docs]'
	@if [ -e /usr/include/libnetfilter_queue/libnetfilter_queue.h ]; then \
	  $(PIP) -e '.[test,netlab]'; \
	else \
	  echo "make: no libnetfilter-queue-dev on this machine: the network lab's fixed-delay tests will skip (.ci/install-netlab installs it)"; \
	fi
	touch $@

# --force: a second `make run` replaces the last one's results in $(OUT) (only the files
# Flotilla writes there; anything else in it stays)
run: $(RUN_STAMP)
	$(VENV)/bin/flotilla run $(SCENARIO) --clock realtime --out $(OUT) --force

# the whole suite: style, types, the house's layers, the documentation site, the tests
test: lint contracts docs pytest

# every core: the tests marked serial (on the wall clock) go to one worker, one at a time
# (tests/conftest.py), and the other workers take everything else; then, alone, the tests that
# load the machine on purpose (exclusive)
pytest: $(TEST_STAMP)
	@# the compiled engine's first compilation (numba's cache, ~/.cache/flotilla), once, before
	@# every worker and every command the tests start would each make it at once
	$(VENV)/bin/flotilla simulate paper --out build/compile-cache --force > /dev/null
	$(PY) -m pytest -q -n auto --dist loadgroup -m "not exclusive"
	$(PY) -m pytest -q -m exclusive

lint: $(TEST_STAMP) typecheck
	$(VENV)/bin/ruff check .

# [tool.importlinter] in pyproject.toml: every import points down the house's layers
contracts: $(TEST_STAMP)
	$(VENV)/bin/lint-imports --no-cache --no-logo

# the documentation site, built strictly: a broken link or a page left out fails
docs: $(TEST_STAMP)
	$(VENV)/bin/sphinx-build -W --keep-going -n -q -b html docs build/docs

typecheck: $(TEST_STAMP)
	@mkdir -p $(TYPECHECK)/flotilla
	@for r in $(ROOMS); do ln -sfn ../../../$$r $(TYPECHECK)/flotilla/$$r; done
	set -o pipefail; MYPYPATH=$(TYPECHECK) $(VENV)/bin/mypy -p flotilla \
	  | sed 's#^$(TYPECHECK)/flotilla/##'

bench: $(RUN_STAMP)
	$(PY) benchmarks/report.py --out BENCHMARKS.md

clean:
	rm -rf $(VENV) runs build .pytest_cache
