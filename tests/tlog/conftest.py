"""Fixtures for the tlog tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from tlog_helpers import REAL_LOG


@pytest.fixture(scope="session")
def real_log_path() -> Path:
    if not REAL_LOG.exists():  # pragma: no cover - the file is part of the repository
        pytest.fail(f"missing test data {REAL_LOG}")
    return REAL_LOG


@pytest.fixture(scope="session")
def real_log(real_log_path):
    from gcs_ptpf.tlog import read_tlog

    return read_tlog(real_log_path)
