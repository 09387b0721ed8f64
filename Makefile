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
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_tlog.py
	$(BIN)/python benchmarks/bench_mock.py --quick
	$(BIN)/python benchmarks/bench_link.py
	$(BIN)/python benchmarks/bench_live.py

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
