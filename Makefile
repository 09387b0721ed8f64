# Two commands on a fresh machine: `make demo` (a mission against bundled mock vehicles) and
# `make test`. Both create the virtual environment when it is missing.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out/demo

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,fast,distributed]'
	$(BIN)/python -m gcs_ptpf.core.warmup
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gcs-ptpf demo --out $(OUT)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy gcs_ptpf sitl_mock
	$(BIN)/python -m pytest -q -n 2 -m "not solo"
	$(BIN)/python -m pytest -q -m solo

lint: $(STAMP)
	$(BIN)/ruff check .

# every benchmark the README quotes, 3 runs each, round-robin: the README's tables with
# median (min-max) per figure, the date, the machine and the load (benchmarks/run_all.py)
bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py --out out/bench.md

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache
