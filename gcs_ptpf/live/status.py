"""Live status in the terminal: a rich table on a TTY, a one-line summary otherwise."""

from __future__ import annotations

import math
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from gcs_ptpf.core.law import LawOutput
    from gcs_ptpf.live.runner import LiveRunner


class StatusView:
    """Context manager; :meth:`update` is called by the loop a few times a second."""

    def __init__(self, mode: str = "auto") -> None:
        if mode == "auto":
            mode = "rich" if sys.stdout.isatty() else "line"
        self.mode = mode
        self._live: Any = None
        self._last_line = -math.inf

    def __enter__(self) -> StatusView:
        if self.mode == "rich":
            from rich.live import Live

            self._live = Live(refresh_per_second=4, transient=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.__exit__(*exc)

    def update(self, runner: LiveRunner, out: LawOutput | None, t: float) -> None:
        if self.mode == "none" or out is None:
            return
        if self.mode == "line":
            now = time.monotonic()
            if now - self._last_line < 2.0:
                return
            self._last_line = now
            worst = float(np.nanmax(np.abs(out.terms.xi1))) if out.terms.xi1.size else 0.0
            active = sum(h.active for h in runner.health)
            print(f"t = {t:6.2f} s  vehicles {active}/{len(runner.links)} active  max |xi1| "
                  f"{worst:.3f}", flush=True)
            return
        self._live.update(self._table(runner, out, t))

    def _table(self, runner: LiveRunner, out: LawOutput, t: float) -> Any:
        from rich.table import Table

        table = Table(title=f"{runner.mission.name}  t = {t:6.2f} s  rate {runner.rate:g} Hz",
                      expand=False)
        for col in ("veh", "mode", "armed", "link age", "rate", "rx/tx/bad/foreign",
                    "|e1|/rho1 x y z", "nearest obstacle", "nearest vehicle", "state"):
            table.add_column(col)
        P = out.terms.e1 + out.q1 + runner.mission.law.delta
        obs = runner.mission.obstacles
        sep = runner.mission.vehicles.separation
        nv = nearest_vehicles(P)
        for i, link in enumerate(runner.links):
            hb = link.heartbeat
            age = (time.monotonic() - link.local.received) * runner.opt.speedup if link.local else math.inf
            xi = np.abs(out.terms.xi1[i])
            xs = " ".join(f"[{_colour(x)}]{x:4.2f}[/]" for x in xi)
            near = "-"
            if obs.count:
                d = np.linalg.norm(obs.at(t).position - P[i], axis=1) - obs.radius
                near = f"{d.min():.2f} m"
            c = link.counters
            h = runner.health[i]
            if np.isfinite(nv[i]):
                colour = "red" if nv[i] < sep else "yellow" if nv[i] < 1.5 * sep else "green"
                near_v = f"[{colour}]{nv[i]:.2f} m[/]"
            else:
                near_v = "-"
            table.add_row(
                str(i + 1), hb.mode if hb else "?", "yes" if hb and hb.armed else "no",
                f"{age * 1e3:.0f} ms", f"{link.rate_hz:.0f} Hz",
                f"{c.received}/{c.sent}/{c.bad}/{c.foreign}", xs, near, near_v,
                "active" if h.active else f"[red]{h.reason}[/]",
            )
        return table


def nearest_vehicles(P: np.ndarray) -> np.ndarray:
    """Each vehicle's distance (N,) to its nearest other vehicle (inf: alone or no state)."""
    from gcs_ptpf.core.separation import nearest_neighbour

    P = np.ascontiguousarray(P, dtype=float)
    n = P.shape[0]
    return nearest_neighbour(P, np.zeros(n, dtype=np.int64), np.inf if n <= 200 else 10.0)


def _colour(xi: float) -> str:
    return "red" if xi >= 0.9 else "yellow" if xi >= 0.7 else "green"
