"""Typed, validated reads from a parsed TOML table, with errors that name the field.

Every accessor takes the key, returns a Python/numpy value, and raises
:class:`~gcs_ptpf.errors.MissionError` as ``"<file>: <section.key>: <reason>"``. A section
remembers which keys were read so :meth:`Section.finish` can refuse unknown keys (a typo in a
gain must not silently fall back to a default).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.errors import MissionError

_MISSING = object()
#: the default of a required key (no default): ``default_of`` returns it
REQUIRED = _MISSING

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


# --- tables described by dataclasses ------------------------------------------------------------
#
# A mission table is read from the dataclass that holds it: each init field is a key of the same
# name, its annotation gives the TOML type, its default is the mission default, and its
# ``metadata`` the checks (``gt``, ``ge``, ``le``, ``allow_inf``, ``choices``, ``minimum``,
# ``maximum``, ``allow_scalar``), or ``toml=False`` (not a key), ``key`` (another name),
# ``kind`` (when the annotation does not say), ``derived`` (the default is computed from other
# fields by the parser; the text is how docs/missions.md states it). One place for a field and
# its default: the dataclass (docs/missions.md, "Adding a field").

#: annotation -> accessor kind
_UNSET = object()
_KINDS = {"float": "number", "int": "integer", "str": "string", "bool": "boolean"}


def default_of(cls: type, name: str) -> Any:
    """The default of dataclass field ``name`` (a fresh one from a factory); ``REQUIRED`` if none."""
    f = _field(cls, name)
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return REQUIRED


def _field(cls: type, name: str) -> dataclasses.Field[Any]:
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def table_fields(cls: type) -> list[dataclasses.Field[Any]]:
    """The fields of ``cls`` that are keys of its mission table, in declaration (= read) order."""
    return [f for f in dataclasses.fields(cls) if f.init and f.metadata.get("toml", True)]


def field_key(f: dataclasses.Field[Any]) -> str:
    return str(f.metadata.get("key", f.name))


def field_kind(f: dataclasses.Field[Any]) -> str:
    """``number``, ``integer``, ``string``, ``boolean``, ``vector`` or the metadata's ``kind``."""
    if "kind" in f.metadata:
        return str(f.metadata["kind"])
    t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    if t in _KINDS:
        return _KINDS[t]
    if "NDArray" in t or "ArrayLike" in t:
        return "vector"
    raise TypeError(f"field {f.name!r}: no TOML kind for annotation {t!r} (give metadata kind=...)")


def read_value(sec: Section, f: dataclasses.Field[Any], default: Any) -> Any:
    """One field's key from ``sec``, checked as its metadata says."""
    m, key, kind = f.metadata, field_key(f), field_kind(f)
    if kind == "number":
        return sec.number(key, default, gt=m.get("gt"), ge=m.get("ge"), le=m.get("le"),
                          allow_inf=m.get("allow_inf", False))
    if kind == "integer":
        return sec.integer(key, default, minimum=m.get("minimum"), maximum=m.get("maximum"))
    if kind == "string":
        return sec.string(key, default, m.get("choices"))
    if kind == "boolean":
        return sec.boolean(key, default)
    if kind == "vector":
        return sec.vector(key, default, gt=m.get("gt"), ge=m.get("ge"),
                          allow_scalar=m.get("allow_scalar", True), allow_inf=m.get("allow_inf", False))
    raise TypeError(f"field {f.name!r}: kind {kind!r} is read by the caller, not by read_fields")


def read_key(sec: Section, cls: type, name: str, default: Any = _UNSET) -> Any:
    """Field ``name`` of ``cls`` read from ``sec`` (default: the dataclass's)."""
    return read_value(sec, _field(cls, name), default_of(cls, name) if default is _UNSET else default)


def read_fields(sec: Section, cls: type, defaults: Mapping[str, Any] | None = None,
                skip: Iterable[str] = ()) -> dict[str, Any]:
    """``cls``'s table keys read from ``sec`` in field order: name -> value.

    ``defaults`` gives the computed default of each ``derived`` field (a value, or a function of
    the values read so far). Fields in ``skip``, of a kind the accessors do not know (a
    sub-table) or keyed in a sub-table (``geofence.min``) are the caller's to read, and so is
    ``sec.finish()``."""
    given = dict(defaults or {})
    skipped = set(skip)
    out: dict[str, Any] = {}
    for f in table_fields(cls):
        if f.name in skipped or field_kind(f) not in _READ_KINDS or "." in field_key(f):
            continue
        if f.name in given:
            default = given[f.name]
            if callable(default):
                default = default(out)
        elif "derived" in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name}: a derived default ({f.metadata['derived']}) "
                            "must be given to read_fields")
        else:
            default = default_of(cls, f.name)
        out[f.name] = read_value(sec, f, default)
    return out


_READ_KINDS = frozenset({"number", "integer", "string", "boolean", "vector"})
