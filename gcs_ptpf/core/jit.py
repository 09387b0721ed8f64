"""Optional compilation of the core's array kernels with numba, chosen by problem size.

Kernels are plain numpy functions (marked with :func:`kernel`) written so that numba's nopython
mode also accepts them: no einsum, no keyword defaults, no Python objects. They run as numpy
everywhere. :func:`fast` returns a numba-compiled twin of a kernel (compiled on first use,
cached on disk) whose calls to other kernels go to *their* twins, so a whole tick runs compiled.

Which to use is a size question, not a taste: at N = 6 numpy's per-call overhead (~1 us a call,
~60 calls a tick) dominates and the compiled twin is 10x faster; at N = 1000 they are even with
2 obstacles and the twin 1.7x faster with 20; at N = 10 000 numpy's vectorised loops (SIMD
transcendental functions) catch up with numba's element loops. Callers pick with
:func:`choose`: compiled up to :data:`SMALL_N` vehicles, numpy above. One source, two speeds.
``GCS_PTPF_JIT=0`` (or no numba installed) disables compilation entirely.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

# LLVM optimisation level 1: compiles the whole law in ~1/3 of the time of the default (3) for
# ~10 % less speed. Set NUMBA_OPT yourself to override.
os.environ.setdefault("NUMBA_OPT", "1")

# numba is imported with the first compiled twin (:func:`fast`), not here: its import, and its
# CPU target's start (which imports scipy.linalg), are most of the start-up of a command that
# runs no compiled kernel (GCS_PTPF_JIT=0, or no kernel call at all; docs/performance.md).
_numba: Any = None
ENABLED: bool = (os.environ.get("GCS_PTPF_JIT", "1") != "0"
                 and importlib.util.find_spec("numba") is not None)


def _numba_module() -> Any:
    """numba, imported on first use."""
    global _numba
    if _numba is None:
        import numba

        _numba = numba
    return _numba
#: vehicles at or below which the compiled twins are used
SMALL_N = int(os.environ.get("GCS_PTPF_JIT_MAX_N", "2000"))

_KERNELS: dict[str, Callable[..., Any]] = {}
_TWINS: dict[str, Callable[..., Any]] = {}
_PACKAGE = Path(__file__).resolve().parents[1]
#: every file that defines kernels: a compiled twin embeds the code of the kernels it calls
KERNEL_FILES = (*sorted((_PACKAGE / "core").glob("*.py")), _PACKAGE / "plant.py",
                _PACKAGE / "metrics.py", _PACKAGE / "sim" / "engine.py")


def cache_dir() -> Path:
    """Where compiled twins are cached: a folder per content hash of :data:`KERNEL_FILES`.

    numba invalidates a cached function when *its own* file changes, not when a kernel it
    calls (in another file) does: a twin compiled before an edit would silently keep the old
    callee. Keying the cache on every kernel file's content makes any edit recompile.
    """
    h = hashlib.sha256()
    for f in KERNEL_FILES:
        h.update(f.name.encode())
        h.update(f.read_bytes() if f.exists() else b"")
    base = os.environ.get("GCS_PTPF_CACHE_DIR")
    root = Path(base) if base else _PACKAGE / "__pycache__" / "numba"
    return root / h.hexdigest()[:16]


def kernel(fn: F) -> F:
    """Register ``fn`` as a kernel; it is returned unchanged (the numpy implementation)."""
    if fn.__name__ in _KERNELS and _KERNELS[fn.__name__] is not fn:
        raise RuntimeError(f"two kernels named {fn.__name__!r}")
    _KERNELS[fn.__name__] = fn
    return fn


def fast(fn: F) -> F:
    """The compiled twin of kernel ``fn`` (``fn`` itself when compilation is off)."""
    if not ENABLED:
        return fn
    name = fn.__name__
    twin = _TWINS.get(name)
    if twin is None:
        nb = _numba_module()
        if not _TWINS:
            nb.config.CACHE_DIR = str(cache_dir())
        g = dict(fn.__globals__)
        twin_fn = types.FunctionType(fn.__code__, g, name, fn.__defaults__, fn.__closure__)
        twin_fn.__qualname__ = fn.__qualname__
        twin_fn.__module__ = fn.__module__
        twin = nb.njit(cache=True, nogil=True)(twin_fn)
        _TWINS[name] = twin
        # Calls from this twin to other kernels go to their twins (resolved at compile time).
        for callee in fn.__code__.co_names:
            if callee in _KERNELS and callee != name:
                g[callee] = fast(_KERNELS[callee])
    return twin  # type: ignore[return-value]


def choose(fn: F, n: int) -> F:
    """``fast(fn)`` for ``n <= SMALL_N`` vehicles, else the numpy ``fn``."""
    return fast(fn) if ENABLED and n <= SMALL_N else fn


def compiled(n: int) -> bool:
    """Whether :func:`choose` gives the compiled twin for ``n`` vehicles (a kernel with an
    element-loop form for the twin, e.g. the vehicle push, is told so by its caller)."""
    return ENABLED and n <= SMALL_N


def backend(n: int | None = None) -> str:
    """'numba <version>' or 'numpy' (for benchmarks and metrics)."""
    if ENABLED and (n is None or n <= SMALL_N):
        return f"numba {_numba_module().__version__}"
    return "numpy"
