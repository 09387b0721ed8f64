"""Every key of a mission file, its type and its default: one dataclass per TOML table.

The defaults live in the dataclasses and only there: the parser (gcs_ptpf/mission.py) reads
each table from its dataclass (:func:`gcs_ptpf.config_reader.read_fields`, or
:func:`~gcs_ptpf.config_reader.default_of` where a key needs more than a check), and
:func:`tables` lists them for ``docs/missions.md``, whose table a test compares with the code
(:func:`check_doc`; python-control checks its docs against ``control.config.defaults`` the same
way). Tables whose typed object is a core class (``[filter]`` is ``FilterParams``) use it; the
classes here are the tables without one (``[control]``, ``[simulation]``, ...).

A default computed from other fields is ``derived``: the dataclass default is its fixed part
(``[simulation] physics_rate`` = 1000 Hz) and the ``derived`` text says the rule, as the doc must.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.config_reader import REQUIRED, default_of, field_key, table_fields
from gcs_ptpf.core.avoidance import AvoidanceParams
from gcs_ptpf.core.controller import ControllerParams
from gcs_ptpf.core.filters import FilterParams
from gcs_ptpf.core.law import LawConfig
from gcs_ptpf.core.obstacles import KINDS
from gcs_ptpf.core.reference import PathReference
from gcs_ptpf.disturbance import GustDisturbance, PaperDisturbance
from gcs_ptpf.frames import Geodetic
from gcs_ptpf.plant import PlantParams

#: PX4 SITL's default home (Zurich), also our default mission origin.
DEFAULT_ORIGIN = Geodetic(47.397742, 8.545594, 488.0)


def _zeros3() -> NDArray[np.float64]:
    return np.zeros(3)


@dataclass(frozen=True, kw_only=True)
class MissionTable:
    """``[mission]``."""

    name: str
    description: str = ""
    duration: float = field(metadata={"gt": 0})
    origin: Geodetic = field(default=DEFAULT_ORIGIN, metadata={"kind": "geodetic"})


@dataclass(frozen=True, kw_only=True)
class ReferenceTable:
    """``[reference]``: which reference; ``line`` keys are :class:`LineTable`'s, ``path`` keys
    :class:`~gcs_ptpf.core.reference.PathReference`'s."""

    kind: str = field(metadata={"choices": ("line", "path")})


@dataclass(frozen=True, kw_only=True)
class LineTable:
    """``[reference]`` with ``kind = "line"``: ``P_d(t) = start + velocity t``."""

    start: NDArray[np.float64]
    velocity: NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class VehiclesTable:
    """``[vehicles]`` keys that are not the plant's (PlantParams) nor the set's (VehicleSet)."""

    count: int = field(metadata={"minimum": 1, "maximum": 100_000})
    sysid_base: int = field(default=1, metadata={"minimum": 1, "maximum": 255})
    spawn: Any = field(default=REQUIRED, metadata={"kind": "table", "doc": "one required"})
    positions: Any = field(default=REQUIRED, metadata={"kind": "matrix", "doc": "one required"})


@dataclass(frozen=True, kw_only=True)
class SpawnTable:
    """``[vehicles.spawn]``: ``kind`` then :class:`RandomSpawn` or :class:`LineSpawn` keys."""

    kind: str = field(default="random", metadata={"choices": ("random", "line")})


@dataclass(frozen=True, kw_only=True)
class RandomSpawn:
    """``[vehicles.spawn]`` with ``kind = "random"``: uniform in a box, reproducible from ``seed``."""

    low: NDArray[np.float64]
    high: NDArray[np.float64]
    seed: int = field(default=0, metadata={"minimum": 0})
    min_spacing: float = field(default=0.0, metadata={"ge": 0})
    assign: str = field(default="index", metadata={"choices": ("index", "nearest")})


@dataclass(frozen=True, kw_only=True)
class LineSpawn:
    """``[vehicles.spawn]`` with ``kind = "line"``: ``start + (i - 1) step``."""

    start: NDArray[np.float64]
    step: NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class FormationTable:
    """``[formation]``: each vector or its per-vehicle rows (``offsets``, ``velocity_offsets``)."""

    offset_step: NDArray[np.float64] = field(default_factory=_zeros3)
    offsets: NDArray[np.float64] | None = field(default=None, metadata={"kind": "matrix"})
    velocity_offset: NDArray[np.float64] = field(default_factory=_zeros3)
    velocity_offsets: NDArray[np.float64] | None = field(default=None, metadata={"kind": "matrix"})
    feedforward: bool = default_of(ControllerParams, "feedforward")


@dataclass(frozen=True, kw_only=True)
class TopologyTable:
    """``[topology]``."""

    kind: str = field(default="edges", metadata={"choices": ("edges", "chain", "complete")})
    edges: list[Any] = field(default_factory=list, metadata={"kind": "raw"})
    pinned: list[int] = field(metadata={"kind": "raw", "derived": "required (`chain`: [1])"})


@dataclass(frozen=True, kw_only=True)
class EnvelopeTable:
    """``[envelope.position]`` and ``[envelope.velocity]``: a PTPF (16) per axis."""

    rho0: NDArray[np.float64] = field(metadata={"gt": 0})
    rho_inf: NDArray[np.float64] = field(metadata={"gt": 0})
    l: NDArray[np.float64] = field(metadata={"gt": 0})
    settling_time: NDArray[np.float64] = field(
        metadata={"gt": 0, "derived": "(rho0 - rho_inf)^(1 + l)"})


@dataclass(frozen=True, kw_only=True)
class AvoidanceTable:
    """``[avoidance]`` beside :class:`~gcs_ptpf.core.avoidance.AvoidanceParams`'s keys."""

    enabled: bool = True


@dataclass(frozen=True, kw_only=True)
class ObstacleTable:
    """One ``[[obstacles]]`` entry (docs/obstacles.md): ``kind = "sphere"`` (a bird: centre
    ``position``, constant ``velocity``) or ``"cylinder"`` (a tree, pole or mast standing on the
    ground: ``centre`` [x, y], ``base`` z, ``height``); both have a ``radius``."""

    kind: str = field(default="sphere", metadata={"choices": KINDS})
    position: NDArray[np.float64] = field(metadata={"allow_scalar": False})
    velocity: NDArray[np.float64] = field(default_factory=_zeros3, metadata={"allow_scalar": False})
    centre: NDArray[np.float64] = field(metadata={"kind": "vector2"})
    base: float = 0.0
    height: float = field(metadata={"gt": 0})
    radius: float = field(metadata={"gt": 0})
    name: str = ""


@dataclass(frozen=True, kw_only=True)
class ControlTable:
    """``[control]``."""

    rate: float = field(default=50.0, metadata={"gt": 0})  # Hz
    hold: str = field(default="zoh", metadata={"choices": ("zoh",)})


@dataclass(frozen=True, kw_only=True)
class SimulationTable:
    """``[simulation]``."""

    physics_rate: float = field(default=1000.0, metadata={
        "gt": 0, "derived": "1000, or `control.rate` when higher"})
    delay_steps: int = field(default=0, metadata={"minimum": 0, "maximum": 10})


@dataclass(frozen=True)
class Table:
    """One TOML table of the doc: its dotted path and the dataclass holding its keys.

    ``only`` keeps some fields of a class that is more than the table (``LawConfig``), ``keys``
    renames fields to their TOML keys, ``derived`` gives the rule of a computed default, for
    classes this package does not own the metadata of."""

    path: str
    cls: type
    only: tuple[str, ...] | None = None
    keys: Mapping[str, str] = field(default_factory=dict)
    derived: Mapping[str, str] = field(default_factory=dict)


def tables() -> tuple[Table, ...]:
    """Every mission table and its dataclass, in the order of docs/missions.md."""
    # the mission's own classes are imported here: they import this module for their defaults
    from gcs_ptpf.mission import CheckSpec, DistributedSpec, DisturbanceSpec, FlightSpec, VehicleSet

    return (
        Table("mission", MissionTable),
        Table("reference", ReferenceTable),
        Table("reference", LineTable),
        Table("reference", PathReference, derived={}),
        Table("vehicles", VehiclesTable),
        Table("vehicles", PlantParams),
        Table("vehicles", VehicleSet),
        Table("vehicles.spawn", SpawnTable),
        Table("vehicles.spawn", RandomSpawn),
        Table("vehicles.spawn", LineSpawn),
        Table("formation", FormationTable),
        Table("topology", TopologyTable),
        Table("filter", FilterParams),
        Table("filter", LawConfig, only=("filter_initial",), keys={"filter_initial": "initial"}),
        Table("envelope.position", EnvelopeTable),
        Table("envelope.velocity", EnvelopeTable),
        Table("controller", ControllerParams, only=("K1", "K2", "v_max", "a_max"),
              derived={"a_max": "`vehicles.a_max`"}),
        Table("avoidance", AvoidanceTable),
        Table("avoidance", AvoidanceParams),
        Table("obstacles", ObstacleTable),
        Table("disturbance", DisturbanceSpec),
        Table("disturbance", PaperDisturbance, only=("scale",)),
        Table("disturbance", GustDisturbance, only=("amplitude", "seed", "modes", "f_min", "f_max")),
        Table("control", ControlTable),
        Table("simulation", SimulationTable),
        Table("check", CheckSpec),
        Table("flight", FlightSpec),
        Table("distributed", DistributedSpec),
    )


def documented_defaults() -> dict[str, tuple[str, Any]]:
    """``section.key`` -> ("value", default) or ("derived", rule text) or ("required", None),
    for every key of :func:`tables`: what ``docs/missions.md`` must say."""
    out: dict[str, tuple[str, Any]] = {}
    for t in tables():
        for f in table_fields(t.cls):
            if t.only is not None and f.name not in t.only:
                continue
            key = f"{t.path}.{t.keys.get(f.name, field_key(f))}"
            rule = t.derived.get(f.name, f.metadata.get("derived") or f.metadata.get("doc"))
            if rule is not None:
                out[key] = ("derived", rule)
                continue
            d = default_of(t.cls, f.name)
            out[key] = ("required", None) if d is REQUIRED else ("value", d)
    return out


# --- docs/missions.md against the code ----------------------------------------------------------

_ROW = re.compile(r"^\|(?P<keys>[^|]*)\|(?P<default>[^|]*)\|")


def _split_top(text: str) -> list[str]:
    """``text`` split at commas outside brackets and parentheses."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        if ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(cur.strip())
            cur = ""
        else:
            cur += ch
    parts.append(cur.strip())
    return parts


def doc_rows(text: str) -> dict[str, str]:
    """``section.key`` -> the doc's default text, from the defaults table of docs/missions.md.

    A row's first cell names keys (``a.b``, then ``c`` for ``a.c``; in ``x / y`` the key is
    ``x`` and ``y`` its alternative, documented in the same row, not checked); its second cell
    gives one default per key, or one for all. Rows naming a table (``[[vehicle]]``,
    ``[spray]``) are the tables' own docs, not keys. Only the table headed
    ``| section.key | default | meaning |`` is read (the doc may hold other tables)."""
    out: dict[str, str] = {}
    in_table = False
    for n, line in enumerate(text.splitlines(), 1):
        row = line.strip()
        if row.replace(" ", "").startswith("|section.key|default|"):
            in_table = True
            continue
        if not row.startswith("|"):
            in_table = False
        m = _ROW.match(row) if in_table else None
        if not m:
            continue
        keys_cell = m["keys"].replace("`", "").strip()
        if not keys_cell or keys_cell.startswith(("[", "-", "section.key")):
            continue
        slots = [[k.strip() for k in item.split("/")] for item in _split_top(keys_cell)]
        # one key: the whole cell is its default (a derived rule may hold a comma)
        defaults = _split_top(m["default"].strip()) if len(slots) > 1 else [m["default"].strip()]
        if len(defaults) == 1:
            defaults = defaults * len(slots)
        if len(defaults) != len(slots):
            out[f"<line {n}>"] = f"{len(slots)} keys but {len(defaults)} defaults"
            continue
        prefix = ""
        for names, default in zip(slots, defaults, strict=True):
            for i, name in enumerate(names):
                if "." in name:
                    prefix = name.rsplit(".", 1)[0]
                    full = name
                else:
                    full = f"{prefix}.{name}"
                out[full] = default if i == 0 else ALTERNATIVE
    return out


def _norm(text: str) -> str:
    return " ".join(text.replace("`", "").split())


def _doc_value(text: str) -> Any:
    """The doc's default as a value: TOML (``[0, 0, 0]``, ``0.5``, ``{lat = ...}``), ``inf``,
    ``-inf``, ``none``/``""`` (nothing), else the bare word (a choice: ``tanh``)."""
    t = text.replace("`", "").strip()
    if t in ("inf", "-inf"):
        return float(t)
    if t == "none":
        return NONE
    if t == '""':
        return ""
    try:
        return tomllib.loads(f"v = {t}")["v"]
    except tomllib.TOMLDecodeError:
        return t


#: the default text of a key named as another key's alternative (``x / y``): not checked
ALTERNATIVE = "<alternative>"
#: the doc's "none": no value (``None``, an empty table) or an empty string
NONE = object()


def _same(code: Any, doc: Any) -> bool:
    if isinstance(code, Geodetic):
        return isinstance(doc, dict) and _same(dataclasses.astuple(code), tuple(
            doc.get(k, 0.0) for k in ("lat", "lon", "alt")))
    if doc is NONE:  # "none" is also a choice's name (disturbance.kind)
        return code is None or code in ("", "none") or (isinstance(code, dict | list) and not code)
    if code is None or (isinstance(code, dict | list) and not code):
        return doc == code
    if isinstance(code, bool) or isinstance(doc, bool):
        return code is doc
    return bool(code == doc)


def _equal(code: Any, doc: Any) -> bool:
    if isinstance(code, np.ndarray | list | tuple) and not isinstance(code, str):
        a = np.asarray(code, dtype=float)
        try:
            b = np.asarray(doc, dtype=float)
        except (TypeError, ValueError):
            return False
        if b.ndim == 0:  # a scalar stands for every axis, as the parser broadcasts it
            b = np.full(a.shape, float(b))
        return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))
    if isinstance(code, float | int) and not isinstance(code, bool):
        return isinstance(doc, float | int) and not isinstance(doc, bool) and (
            float(code) == float(doc) or (math.isnan(float(code)) and math.isnan(float(doc))))
    return _same(code, doc)


def render(how: str, value: Any) -> str:
    """A default as docs/missions.md writes it (TOML values, ``inf``, choices in backticks)."""
    if how == "required":
        return "required"
    if how == "derived":
        return str(value)
    if isinstance(value, Geodetic):
        return f"`{{lat = {_num(value.lat)}, lon = {_num(value.lon)}, alt = {_num(value.alt)}}}`"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f"`{value}`" if value else '""'
    if value is None or (isinstance(value, dict | list) and not value):
        return "none" if value is None else ("[]" if isinstance(value, list) else "none")
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return _num(float(a))
    return "[" + ", ".join(_num(x) for x in a.tolist()) + "]"


def _num(x: float) -> str:
    """``x`` short (``0.5``, ``1000``, ``inf``) when that is exact, else in full."""
    short = f"{x:g}"
    return short if float(short) == x else repr(x)


def check_doc(text: str) -> list[str]:
    """Where the doc's defaults table and the code disagree, one line each ([] when they agree):
    a key the code has and the doc lacks, a key the doc has and the code lacks, a default that
    differs."""
    code = documented_defaults()
    doc = doc_rows(text)
    problems = [f"docs/missions.md {k}: {v}" for k, v in doc.items() if k.startswith("<line")]
    for key, (how, value) in sorted(code.items()):
        if key not in doc:
            problems.append(f"{key}: not in docs/missions.md (the code's default: "
                            f"{render(how, value)})")
            continue
        said = doc[key]
        if said == ALTERNATIVE:
            continue
        if how == "required":
            ok = _norm(said) == "required"
        elif how == "derived":
            ok = _norm(said) == _norm(str(value))
        else:
            ok = _equal(value, _doc_value(said))
        if not ok:
            problems.append(f"{key}: docs/missions.md says {said!r}, the code {render(how, value)}")
    for key in sorted(set(doc) - set(code)):
        if not key.startswith("<line"):
            problems.append(f"{key}: in docs/missions.md but not a field of any table in the code")
    return problems
