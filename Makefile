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
	touch $(STAMP)

# the kernels compile once (minutes on a fresh clone, seconds from the cache afterwards)
demo: $(STAMP)
	$(BIN)/python -m gcs_ptpf.core.warmup
	$(BIN)/gcs-ptpf demo --out $(OUT)

# Three phases, to fit two cores: (1) numba compiles the kernels on one core while the other runs
# ruff, mypy and the tests that need no compiled kernel (the mock, which is independent of
# gcs_ptpf's kernels, and the parsers/codecs; run on numpy, GCS_PTPF_JIT=0); (2) the rest on two
# workers; (3) the real-time multi-process swarm flights alone.
NOJIT_TESTS := tests/mock tests/test_frames.py tests/test_wire.py tests/test_mission_fields.py \
	tests/test_mission_errors.py tests/test_mission.py tests/tlog/test_tlog_reader.py \
	tests/tlog/test_tlog_real_log.py tests/tlog/test_tlog_imports.py tests/test_identify.py \
	tests/live/test_autopilots.py tests/live/test_runner_parts.py tests/field/test_coverage.py \
	tests/test_sysid_per_link.py
SOLO_TESTS := tests/distributed/test_agent_flights.py

test: $(STAMP)
	$(BIN)/python -m gcs_ptpf.core.warmup > $(VENV)/warmup.log 2>&1 & warm=$$!; \
	  $(BIN)/ruff check . && $(BIN)/mypy gcs_ptpf sitl_mock \
	    && GCS_PTPF_JIT=0 $(BIN)/python -m pytest -q $(NOJIT_TESTS); first=$$?; \
	  wait $$warm; compiled=$$?; cat $(VENV)/warmup.log; \
	  test $$first -eq 0 && test $$compiled -eq 0
	$(BIN)/python -m pytest -q -n 2 -m "not solo" $(addprefix --ignore=,$(NOJIT_TESTS))
	$(BIN)/python -m pytest -q -m solo $(SOLO_TESTS)

lint: $(STAMP)
	$(BIN)/ruff check .

# every benchmark the README quotes, 3 runs each, round-robin: the README's tables with
# median (min-max) per figure, the date, the machine and the load (benchmarks/run_all.py)
bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py --out out/bench.md

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache
