# The two set-up commands of the README: `make run` and `make test`.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SCENARIO ?= launch/scenarios/paper.toml
OUT    ?= runs/paper

.PHONY: run test lint bench clean

$(PY):
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet -e '.[test]'
	@# netfilterqueue compiles against libnetfilter-queue-dev: without it, only the lab's fixed
	@# delay is missing, and its tests say so
	$(PY) -m pip install --quiet -e '.[test,netlab]' \
	  || echo "make: netfilterqueue not installed (no libnetfilter-queue-dev?): the network lab's delay tests will skip"
	touch $(STAMP)

# --force: a second `make run` replaces the last one's results in $(OUT) (only the files
# Flotilla writes there; anything else in it stays)
run: $(STAMP)
	$(VENV)/bin/flotilla run $(SCENARIO) --clock realtime --out $(OUT) --force

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy common launch agents leader observer
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy common launch agents leader observer

bench: $(STAMP)
	$(PY) benchmarks/report.py --out BENCHMARKS.md

clean:
	rm -rf $(VENV) runs .pytest_cache
