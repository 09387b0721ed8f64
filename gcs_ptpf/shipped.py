"""The missions shipped with the package, found by name from a checkout or an installed wheel.

``mission_configs/`` is their one home in the source tree (documented, edited, referenced by the
tests and docs); ``gcs_ptpf/missions`` is a symlink to it, so the wheel carries them as package
data (``pyproject.toml``: ``gcs_ptpf = ["missions/*.toml", ...]``) and an installed copy finds
them next to its own modules. A checkout whose symlink was not created (e.g. git on Windows
without symlinks) falls back to ``mission_configs/`` beside the package. docs/missions.md.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def missions_dir() -> Path:
    """The folder holding the shipped missions (the package's ``missions``, else the checkout's
    ``mission_configs``)."""
    for candidate in (_PACKAGE / "missions", _PACKAGE.parent / "mission_configs"):
        if candidate.is_dir() and any(candidate.glob("*.toml")):
            return candidate.resolve()  # in a checkout: mission_configs/, as the docs name it
    return _PACKAGE / "missions"


@dataclass(frozen=True)
class ShippedMission:
    name: str  # its path in the folder without .toml: what `gcs-ptpf check NAME` accepts
    description: str
    path: Path


def shipped_missions() -> list[ShippedMission]:
    """Every shipped mission, by name, with its ``[mission].description``: the folder's own
    files first (``paper_flight``), then those in sub-folders (``fields/rectangle_4ha``)."""
    root = missions_dir()
    out = []
    paths = sorted(root.glob("*.toml")) + sorted(p for p in root.glob("*/**/*.toml"))
    for path in paths:
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
            desc = str(data.get("mission", {}).get("description", ""))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            desc = f"(unreadable: {exc})"
        out.append(ShippedMission(path.relative_to(root).with_suffix("").as_posix(), desc, path))
    return out


def resolve_mission(spec: str | Path) -> Path:
    """``spec`` as a path when that file exists, else the shipped mission of that name
    (``paper_flight``, ``paper_flight.toml``, ``fields/rectangle_4ha``), else ``spec`` unchanged
    (the caller's read fails and names it)."""
    p = Path(spec)
    if p.exists() or p.is_absolute() or ".." in p.parts:
        return p
    candidate = missions_dir() / (p if p.suffix == ".toml" else p.with_name(p.name + ".toml"))
    return candidate if candidate.is_file() else p


def names() -> list[str]:
    return [m.name for m in shipped_missions()]
