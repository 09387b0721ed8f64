"""Optional compilation of the core's array kernels with numba.

The kernels are plain numpy code written so that numba's nopython mode also accepts it (no
einsum, no keyword defaults, no Python objects). With numba installed (the ``fast`` extra) they
are compiled on first use and cached; without it, or with ``GCS_PTPF_JIT=0``, the very same
functions run as ordinary numpy. One source, two speeds: at N = 6 numpy's per-call overhead
(~1 us a call, ~60 calls a step) dominates, and compilation removes it.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

try:  # pragma: no cover - depends on the environment
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None

ENABLED: bool = _numba is not None and os.environ.get("GCS_PTPF_JIT", "1") != "0"


def jit(fn: F) -> F:
    """Compile ``fn`` with ``numba.njit(cache=True)`` when enabled; otherwise return it unchanged."""
    if not ENABLED:
        return fn
    return _numba.njit(cache=True, nogil=True)(fn)  # type: ignore[no-any-return,union-attr]


def backend() -> str:
    """'numba <version>' or 'numpy' (for benchmarks and metrics)."""
    return f"numba {_numba.__version__}" if ENABLED and _numba is not None else "numpy"
