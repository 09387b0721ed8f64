"""One agent's flight, tick by tick, in a file the swarm merges (and a test compares).

Fixed-width float64 rows appended as the flight goes (flushed every ``FLUSH`` ticks), so an
agent killed outright leaves everything up to its last ticks. Columns, in order (``COLUMNS``):
tick, mission t, the agent's clock at the tick's end (the clock the vehicles' ground truth is
sampled on), active, P, Q, q1, q2, v, u (sent), u_avoid, rho1, rho2, saturated, nonfinite,
|u| raw, the filter state F (q1, q2, F1, F2: 12), exact (every in-neighbour message of the
previous tick used), then avoid_active per obstacle.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FLUSH = 25
COLUMNS: list[tuple[str, int]] = [
    ("tick", 1), ("t", 1), ("clock", 1), ("active", 1), ("P", 3), ("Q", 3), ("q1", 3), ("q2", 3),
    ("v", 3), ("u", 3), ("u_avoid", 3), ("rho1", 3), ("rho2", 3), ("saturated", 1),
    ("nonfinite", 1), ("raw_norm", 1), ("F", 12), ("exact", 1),
]


def width(obstacles: int) -> int:
    return sum(w for _n, w in COLUMNS) + obstacles


class TickRecord:
    """Appends rows to ``path`` (``path.json``: the header)."""

    def __init__(self, path: Path, vehicle: int, obstacles: int, h: float) -> None:
        self.path = Path(path)
        self.m = obstacles
        self.path.parent.mkdir(parents=True, exist_ok=True)
        header = {"format": "gcs-ptpf agent record 1", "vehicle": vehicle, "obstacles": obstacles,
                  "h": h, "columns": COLUMNS}
        Path(str(path) + ".json").write_text(json.dumps(header) + "\n", encoding="utf-8")
        self._f = open(self.path, "wb")  # noqa: SIM115 (kept open for the flight)
        self._rows: list[NDArray[np.float64]] = []

    def add(self, **values: Any) -> None:
        row = [np.ravel(np.asarray(values[name], dtype=float))[:w] for name, w in COLUMNS]
        av = np.ravel(np.asarray(values.get("avoid_active", np.zeros(self.m)), dtype=float))[: self.m]
        self._rows.append(np.concatenate([*row, av, np.zeros(self.m - av.size)]))
        if len(self._rows) >= FLUSH:
            self.flush()

    def flush(self) -> None:
        if self._rows:
            self._f.write(np.stack(self._rows).tobytes())
            self._f.flush()
            self._rows.clear()

    def close(self) -> None:
        self.flush()
        self._f.close()


def read_record(path: Path) -> dict[str, Any]:
    """The columns of a record as arrays (rows, width) plus the header's ``vehicle``, ``h``."""
    header = json.loads(Path(str(path) + ".json").read_text(encoding="utf-8"))
    m = int(header["obstacles"])
    raw = np.frombuffer(Path(path).read_bytes(), dtype=np.float64)
    w = width(m)
    raw = raw[: raw.size - raw.size % w].reshape(-1, w)
    out: dict[str, Any] = {"vehicle": int(header["vehicle"]), "h": float(header["h"])}
    c = 0
    for name, n in COLUMNS:
        out[name] = raw[:, c] if n == 1 else raw[:, c : c + n]
        c += n
    out["avoid_active"] = raw[:, c : c + m] > 0.5
    out["F"] = out["F"].reshape(-1, 4, 3)
    out["tick"] = out["tick"].astype(np.int64)
    return out
