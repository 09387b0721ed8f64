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
            return candidate
    return _PACKAGE / "missions"


@dataclass(frozen=True)
class ShippedMission:
    name: str  # the file's stem: what `gcs-ptpf check NAME` accepts
    description: str
    path: Path


def shipped_missions() -> list[ShippedMission]:
    """Every shipped mission, by name, with its ``[mission].description``."""
    out = []
    for path in sorted(missions_dir().glob("*.toml")):
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
            desc = str(data.get("mission", {}).get("description", ""))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            desc = f"(unreadable: {exc})"
        out.append(ShippedMission(path.stem, desc, path))
    return out


def resolve_mission(spec: str | Path) -> Path:
    """``spec`` as a path when that file exists, else the shipped mission of that name
    (``paper_flight`` or ``paper_flight.toml``), else ``spec`` unchanged (the caller's read fails
    and names it)."""
    p = Path(spec)
    if p.exists():
        return p
    if len(p.parts) == 1:  # a bare name, never a path into some folder
        stem = p.stem if p.suffix == ".toml" else p.name
        candidate = missions_dir() / f"{stem}.toml"
        if candidate.is_file():
            return candidate
    return p


def names() -> list[str]:
    return [m.name for m in shipped_missions()]
