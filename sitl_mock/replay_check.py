"""Replay a recorded step-and-chirp flight through the mock's own vehicle model, offline.

The shared logs (``px4_sih_accel_steps.tlog``, ``arducopter_default_accel_steps.tlog``; see
``tests/data/README.md`` or ``../shared/data/tlogs/README.md``) hold every acceleration-only
SET_POSITION_TARGET_LOCAL_NED (mask 3135) a ground station sent to a real PX4 SIH / ArduCopter
SITL vehicle, and the vehicle's LOCAL_POSITION_NED. :func:`replay` feeds the same setpoints, at
the times they were sent, into exactly what a mock vehicle runs (one
:class:`~sitl_mock.control.ControlBank` row in acceleration-only mode + one
:class:`~sitl_mock.dynamics.VehicleDynamics`), started at the recorded state at the first
segment of the schedule (the vehicle is airborne, after its take-off), **re-anchored** to the
recorded position and velocity at the start of every segment (0.4-4 s apart; ``--no-anchor``:
one open-loop run), and
compares the mock's velocity with the recorded one at every LOCAL_POSITION_NED sample:
RMS error per axis over the recorded velocity's RMS per axis.

Several candidate profiles can be replayed at once (one per row: the model is vectorised), which
is how the profiles' airframe numbers were fitted (:func:`fit`).

    python -m sitl_mock.replay_check            # table + docs/figures/mock_vs_*.png
    python benchmarks/mock_vs_logs.py           # the same
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_mock.control import ControlBank
from sitl_mock.dynamics import VehicleDynamics
from sitl_mock.response import ResponseProfile, load_profile

ROOT = Path(__file__).resolve().parent.parent
LOG_DIRS = (ROOT / "tests" / "data", ROOT.parent / "shared" / "data" / "tlogs")  # the copy, then ../shared
LOGS = {"px4": "px4_sih_accel_steps.tlog", "ardupilot": "arducopter_default_accel_steps.tlog"}
AXES = ("north", "east", "down")
#: Longest open-loop stretch of a replay, s (see :func:`replay`).
ANCHOR_HORIZON = 2.0
#: The shared logs' constant acceleration offset (NED, m/s^2): what the real vehicle did on top of
#: its setpoints at rest (estimated with the profiles by :func:`fit`; see docs/mock.md).
TRIM: dict[str, tuple[float, float, float]] = {
    "px4_sih_accel_steps.tlog": (-0.125, 0.1, -0.05),
    "arducopter_default_accel_steps.tlog": (0.0, 0.0, 0.0),
}


@dataclass(frozen=True)
class Flight:
    """One recorded flight, in the log's local NED, times in s from the first setpoint."""

    name: str
    t_sp: NDArray[np.float64]  # setpoint send times
    acc_sp: NDArray[np.float64]  # (K, 3) commanded accelerations, NED
    t: NDArray[np.float64]  # LOCAL_POSITION_NED receive times
    pos: NDArray[np.float64]  # (M, 3) NED
    vel: NDArray[np.float64]  # (M, 3) NED
    segments: list[dict[str, Any]]  # the schedule (kind, axis, value, t_start, t_end: s)


def find_log(name: str) -> Path:
    for d in LOG_DIRS:
        p = d / name
        if p.is_file():
            return p
    raise FileNotFoundError(f"{name}: not in {', '.join(str(d) for d in LOG_DIRS)}")


def load_flight(which: str) -> Flight:
    """``px4`` or ``ardupilot`` (the shared step logs), or a path to such a .tlog."""
    from gcs_ptpf.tlog import read_tlog

    path = find_log(LOGS[which]) if which in LOGS else Path(which)
    log = read_tlog(path)
    sp = log.table("SET_POSITION_TARGET_LOCAL_NED")
    sp = sp.select(sp["target_system"] == 1) if len(sp) else sp
    lp = log.table("LOCAL_POSITION_NED", sysid=1)
    t0 = float(sp.time_us[0]) / 1e6
    segs: list[dict[str, Any]] = []
    side = Path(str(path) + ".segments.json")
    if side.is_file():
        for s in json.loads(side.read_text())["segments"]:
            segs.append({**s, "t_start": s["t_start"] - t0, "t_end": s["t_end"] - t0})
    return Flight(
        name=path.name,
        t_sp=sp.time_us / 1e6 - t0,
        acc_sp=np.stack([sp["afx"], sp["afy"], sp["afz"]], axis=1).astype(float),
        t=lp.time_us / 1e6 - t0,
        pos=np.stack([lp["x"], lp["y"], lp["z"]], axis=1).astype(float),
        vel=np.stack([lp["vx"], lp["vy"], lp["vz"]], axis=1).astype(float),
        segments=segs,
    )


def _enu(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """NED <-> ENU (its own inverse)."""
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def replay(
    flight: Flight, profiles: ResponseProfile | Sequence[ResponseProfile],
    physics_rate: float = 1000.0, t_end: float | None = None, anchor: bool = True,
    trim: ArrayLike | None = None, horizon: float = ANCHOR_HORIZON,
) -> NDArray[np.float64]:
    """The mock's velocity (R, M, 3; NED) at every recorded sample time, for R profiles.

    ``anchor``: at the start of every segment of the schedule, and at least every ``horizon``
    seconds within a long one (the 20 s chirps; ``inf``: segment starts only), the mock's
    position and velocity are reset to the recorded ones (its attitude, thrust, dead-time buffer
    and controller state carry on; ArduCopter's integrated targets move with it, keeping its
    tracking error). Without it the replay is one open-loop run, whose velocity drifts with
    every small bias the real vehicle's closed loop (the ground station's weak position hold)
    compensated.

    ``trim``: a constant acceleration (NED, m/s^2; (3,) or one row per profile) the recorded
    vehicle had on top of its setpoints (its environment: PX4 SIH shows ~0.1 m/s^2 of it),
    given to the mock as a constant disturbance (its wind input); None: :data:`TRIM` for the
    shared logs, else 0."""
    profs = [profiles] if isinstance(profiles, ResponseProfile) else list(profiles)
    r = len(profs)
    h = 1.0 / physics_rate
    # Start at the recorded state at the start of the schedule (after the take-off), in ENU,
    # hovering; setpoints before it are skipped.
    ts0 = start_time(flight)
    k0 = int(np.searchsorted(flight.t, ts0))
    p0 = _enu(flight.pos[k0])
    p0[2] = max(p0[2], 0.0) + 100.0  # far from the ground: the replay is about the air
    v0 = _enu(flight.vel[k0])
    if trim is None:
        trim = TRIM.get(flight.name, (0.0, 0.0, 0.0))
    d_enu = _enu(np.broadcast_to(np.asarray(trim, dtype=float), (r, 3)).copy())
    dyn = VehicleDynamics(np.tile(p0, (r, 1)), np.tile(v0, (r, 1)), profs, lambda t: d_enu,
                          physics_rate, ground=False)
    dyn.reset_hover()
    ctl = ControlBank(r)
    for i, p in enumerate(profs):
        ctl.configure(p, [i])
    rates = [p.ctrl_rate if p.ctrl_rate > 0 else physics_rate for p in profs]
    every = max(1, round(physics_rate / max(rates)))
    t_stop = float(flight.t[-1] if t_end is None else t_end)
    n = round((t_stop - ts0) / h)
    ts = flight.t
    out = np.full((r, len(ts), 3), np.nan)
    j = k0
    ksp = max(0, int(np.searchsorted(flight.t_sp, ts0, side="right")) - 1)
    nsp = len(flight.t_sp)
    acc_enu = _enu(flight.acc_sp)
    u = np.zeros((r, 3))
    anchors: list[float] = []
    if anchor:
        starts = sorted(s["t_start"] for s in flight.segments if s["t_start"] > ts0)
        edges = [ts0, *starts, t_stop]
        for a, b in itertools.pairwise(edges):
            if a > ts0:
                anchors.append(a)
            if math.isfinite(horizon) and b - a > horizon:
                k = math.ceil((b - a) / horizon)
                anchors.extend(a + (b - a) * np.arange(1, k) / k)
    ka = 0
    off = p0 - _enu(flight.pos[k0])  # the replay flies 100 m higher
    for step in range(n + 1):
        t = ts0 + step * h
        if ka < len(anchors) and anchors[ka] <= t:
            ka += 1
            pr = _enu(np.array([np.interp(t, flight.t, flight.pos[:, k]) for k in range(3)])) + off
            vr = _enu(np.array([np.interp(t, flight.t, flight.vel[:, k]) for k in range(3)]))
            dp = pr[None] - dyn.P
            dv = vr[None] - dyn.Q
            dyn.P[:] = pr
            dyn.Q[:] = vr
            ctl.ipos += np.where(ctl.int_pos, dp, 0.0)
            ctl.ivel += np.where(ctl.int_vel, dv, 0.0)
        while ksp < nsp and flight.t_sp[ksp] <= t:
            a = tuple(acc_enu[ksp])
            for i in range(r):
                ctl.set_accel(i, a)
            ksp += 1
        while j < len(ts) and ts[j] <= t:
            out[:, j] = dyn.Q
            j += 1
        if step % every == 0:
            u = ctl.command(dyn.P, dyn.Q, dyn.accel, every * h)
        dyn.step(u, t, h)
    return _enu(out)


def start_time(flight: Flight) -> float:
    """Where a replay starts: the first segment of the schedule (the vehicle is airborne)."""
    return max(0.0, float(flight.segments[0]["t_start"])) if flight.segments else 0.0


def window(flight: Flight) -> NDArray[np.bool_]:
    """The samples compared: from the start of the schedule to the last setpoint."""
    return (flight.t >= start_time(flight)) & (flight.t <= flight.t_sp[-1])


def axis_block(flight: Flight, axis: int) -> NDArray[np.bool_]:
    """The samples of the schedule's block for ``axis``: its steps, the zero/hold segments
    between them and its chirp (the segments tagged with that axis)."""
    m = np.zeros(len(flight.t), dtype=bool)
    for s in flight.segments:
        if s["axis"] == axis:
            m |= (flight.t >= s["t_start"]) & (flight.t < s["t_end"])
    return m & window(flight)


def rms_fractions(flight: Flight, vel: NDArray[np.float64], blocks: bool = True,
                  ) -> NDArray[np.float64]:
    """RMS(mock - recorded) / RMS(recorded), per axis (R, 3). ``blocks``: each axis over its
    own block of the schedule (:func:`axis_block`); else all axes over the whole :func:`window`
    (the quiet axes then weigh in with the estimator's slow velocity wander)."""
    out = np.empty((vel.shape[0], 3))
    for k in range(3):
        m = axis_block(flight, k) if blocks and flight.segments else window(flight)
        rec = flight.vel[m, k]
        err = vel[:, m, k] - rec[None]
        out[:, k] = np.sqrt(np.nanmean(err**2, axis=1)) / np.sqrt(np.mean(rec**2))
    return out


def fit(
    flight: Flight, base: ResponseProfile, grid: dict[str, Sequence[float]],
    axes: Sequence[int], rounds: int = 2, physics_rate: float = 1000.0,
) -> tuple[ResponseProfile, float, tuple[float, float, float]]:
    """Coordinate search: each parameter of ``grid`` in turn over its candidate values (all
    candidates replayed at once), keeping the best mean RMS fraction over ``axes``.
    ``trim_n``/``trim_e``/``trim_d`` in ``grid`` search the log's constant offset (see
    :func:`replay`). Returns the best profile, its score and the trim."""
    best = base
    score = math.inf
    trim = np.array(TRIM.get(flight.name, (0.0, 0.0, 0.0)), dtype=float)
    for _ in range(rounds):
        for name, values in grid.items():
            if name.startswith("trim_"):  # the log's constant offset, not a profile number
                k_ax = "ned".index(name[-1])
                trims = np.tile(trim, (len(values), 1))
                trims[:, k_ax] = values
                cands = [best] * len(values)
            else:
                cands = [dataclasses.replace(best, **_field_value(name, v)) for v in values]
                trims = np.tile(trim, (len(values), 1))
            vel = replay(flight, cands, physics_rate, trim=trims)
            s = rms_fractions(flight, vel)[:, list(axes)].mean(axis=1)
            k = int(np.argmin(s))
            if s[k] < score:
                best, score, trim = cands[k], float(s[k]), trims[k]
    return best, score, (float(trim[0]), float(trim[1]), float(trim[2]))



def _field_value(name: str, value: float) -> dict[str, Any]:
    """``{name: value}`` for ``dataclasses.replace`` (one profile number, by name)."""
    return {name: float(value)}


def figure(flight: Flight, vel: NDArray[np.float64], title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = window(flight)
    fig, axs = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    for k, ax in enumerate(axs):
        ax.plot(flight.t[w], flight.vel[w, k], lw=1.0, label="recorded")
        ax.plot(flight.t[w], vel[w, k], lw=0.8, label="mock replay")
        ax.set_ylabel(f"v {AXES[k]} (m/s)")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="upper right")
    axs[-1].set_xlabel("s since the first setpoint")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"),
                    help="directory for mock_vs_px4.png, mock_vs_ardupilot.png ('' = none)")
    ap.add_argument("--physics-rate", type=float, default=1000.0)
    ap.add_argument("--quick", action="store_true", help="only the headline replay")
    args = ap.parse_args(argv)
    rows = []
    variants: list[tuple[str, dict[str, Any]]] = [
        (f"anchored, horizon {ANCHOR_HORIZON:g} s", {"horizon": ANCHOR_HORIZON})]
    if not args.quick:
        variants += [("anchored at segment starts", {"horizon": math.inf}),
                     ("open loop (no anchor)", {"anchor": False})]
    for which in ("px4", "ardupilot"):
        fl = load_flight(which)
        prof = load_profile(which)
        for k, (how, kw) in enumerate(variants):
            vel = replay(fl, prof, args.physics_rate, **kw)
            fr = rms_fractions(fl, vel)[0]
            rows.append((fl.name, which, how, "axis blocks", fr))
            rows.append((fl.name, which, how, "whole flight",
                         rms_fractions(fl, vel, blocks=False)[0]))
            if k == 0 and args.figures:
                figure(fl, vel[0], f"{fl.name}: recorded vs mock ({which} profile, {how}); "
                       "RMS error " + ", ".join(f"{a} {100 * x:.1f} %"
                                                for a, x in zip(AXES, fr, strict=True)),
                       Path(args.figures) / f"mock_vs_{which}.png")
    lines = ["| log | profile | replay | metric | north | east | down |",
             "|---|---|---|---|---|---|---|"]
    for log, prof_name, how, metric, fr in rows:
        lines.append(f"| {log} | {prof_name} | {how} | {metric} | "
                     + " | ".join(f"{100 * x:.1f} %" for x in fr) + " |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
