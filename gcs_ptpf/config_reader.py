"""Typed, validated reads from a parsed TOML table, with errors that name the field.

Every accessor takes the key, returns a Python/numpy value, and raises
:class:`~gcs_ptpf.errors.MissionError` as ``"<file>: <section.key>: <reason>"``. A section
remembers which keys were read so :meth:`Section.finish` can refuse unknown keys (a typo in a
gain must not silently fall back to a default).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.errors import MissionError

_MISSING = object()

#: how alike an unknown key and a known one must be to suggest the known one (difflib ratio)
SIMILAR = 0.75


def similar(word: str, candidates: Iterable[str]) -> str | None:
    """The candidate ``word`` is most probably a typo of (case-insensitive), or ``None``."""
    by_lower: dict[str, str] = {}
    for c in candidates:
        by_lower.setdefault(c.lower(), c)
    close = difflib.get_close_matches(word.lower(), list(by_lower), n=1, cutoff=SIMILAR)
    return by_lower[close[0]] if close else None


class Section:
    """A view of one TOML table with a dotted path for messages."""

    def __init__(self, data: Any, path: str, source: str, known: Iterable[str] = ()) -> None:
        if not isinstance(data, dict):
            where = path or "top level"
            raise MissionError(f"{source}: {where}: expected a table, got {type(data).__name__}")
        self.data = data
        self.path = path
        self.source = source
        self._used: set[str] = set()
        self._known: set[str] = set()  # keys asked about (read or tested): the typo targets
        #: keys declared valid up front: never taken for a typo of a missing required key
        self.declared = frozenset(known)

    def where(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def fail(self, key: str, reason: str) -> MissionError:
        return MissionError(f"{self.source}: {self.where(key)}: {reason}")

    def has(self, key: str) -> bool:
        self._known.add(key)
        return key in self.data

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        self._used.add(key)
        self._known.add(key)
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            typo = similar(key, (k for k in self.data if k not in self._used | self.declared))
            if typo is not None:
                raise self.fail(typo, f"unknown field {typo!r} (did you mean {key!r}? "
                                      f"{self.where(key)} is required)")
            raise self.fail(key, "is required")
        return default

    def section(self, key: str, required: bool = False) -> Section:
        value = self.raw(key, _MISSING if required else {})
        return Section(value, self.where(key), self.source)

    def sections(self, key: str) -> list[Section]:
        value = self.raw(key, [])
        if not isinstance(value, list):
            raise self.fail(key, "must be an array of tables ([[...]])")
        return [Section(v, f"{self.where(key)}[{i}]", self.source) for i, v in enumerate(value)]

    def string(self, key: str, default: Any = _MISSING, choices: Sequence[str] | None = None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.fail(key, f"must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.fail(key, f"must be one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.fail(key, f"must be true or false, got {v!r}")
        return v

    def integer(self, key: str, default: Any = _MISSING, minimum: int | None = None,
                maximum: int | None = None) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(key, f"must be an integer, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {v}")
        if maximum is not None and v > maximum:
            raise self.fail(key, f"must be <= {maximum}, got {v}")
        return v

    def number(self, key: str, default: Any = _MISSING, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None, allow_inf: bool = False) -> float:
        v = self.raw(key, default)
        return self._check_number(key, v, gt=gt, ge=ge, le=le, allow_inf=allow_inf)

    def _check_number(self, key: str, v: Any, *, gt: float | None = None, ge: float | None = None,
                      le: float | None = None, allow_inf: bool = False) -> float:
        if isinstance(v, str) and v.lower() in ("inf", "+inf", "infinity") and allow_inf:
            v = math.inf
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(key, f"must be a number, got {v!r}")
        x = float(v)
        if math.isnan(x):
            raise self.fail(key, "must not be NaN")
        if math.isinf(x) and not allow_inf:
            raise self.fail(key, "must be finite")
        if gt is not None and not x > gt:
            raise self.fail(key, f"must be > {gt}, got {x}")
        if ge is not None and not x >= ge:
            raise self.fail(key, f"must be >= {ge}, got {x}")
        if le is not None and not x <= le:
            raise self.fail(key, f"must be <= {le}, got {x}")
        return x

    def vector(self, key: str, default: Any = _MISSING, *, length: int = 3, gt: float | None = None,
               ge: float | None = None, allow_scalar: bool = True, allow_inf: bool = False
               ) -> NDArray[np.float64]:
        """A length-``length`` vector; a scalar is broadcast when ``allow_scalar``."""
        v = self.raw(key, default)
        if allow_scalar and (isinstance(v, int | float) and not isinstance(v, bool)):
            v = [v] * length
        if not isinstance(v, list | tuple | np.ndarray) or len(v) != length:
            raise self.fail(key, f"must be a list of {length} numbers, got {v!r}")
        out = np.array(
            [self._check_number(f"{key}[{i}]", x, gt=gt, ge=ge, allow_inf=allow_inf)
             for i, x in enumerate(v)]
        )
        return out

    def matrix(self, key: str, default: Any = _MISSING, *, columns: int = 3) -> NDArray[np.float64]:
        """A list of rows of ``columns`` finite numbers: (rows, columns)."""
        v = self.raw(key, default)
        if not isinstance(v, list | tuple):
            raise self.fail(key, f"must be a list of [{', '.join(['x'] * columns)}] rows")
        rows = []
        for i, row in enumerate(v):
            if not isinstance(row, list | tuple) or len(row) != columns:
                raise self.fail(f"{key}[{i}]", f"must be a list of {columns} numbers, got {row!r}")
            rows.append([self._check_number(f"{key}[{i}][{j}]", x) for j, x in enumerate(row)])
        return np.array(rows, dtype=float).reshape(-1, columns)

    def finish(self) -> None:
        """Refuse keys this section does not know."""
        unknown = sorted(set(self.data) - self._used)
        if not unknown:
            return
        absent = self._known - set(self.data)  # a typo replaces a key, so prefer the absent ones
        items = []
        for k in unknown:
            guess = similar(k, absent) or similar(k, self._known - {k})
            items.append(f"{k!r} (did you mean {guess!r}?)" if guess else repr(k))
        label = "unknown field" if len(unknown) == 1 else "unknown field(s)"
        raise MissionError(f"{self.source}: {self.path or 'top level'}: {label} " + ", ".join(items))
