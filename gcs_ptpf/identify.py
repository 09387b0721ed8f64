"""Fit each vehicle's response to acceleration setpoints from a .tlog (``gcs-ptpf identify``).

Model, per axis (design note: ``docs/identify.md``)::

    a_c(t)  commanded acceleration, held between setpoints (zero-order hold)
      -> [jerk limit: d/dt of the demand limited to +-jerk_max]       (optional)
      -> [clamp to +-a_max]                                            (optional)
      -> dead time dead_time_s
      -> first-order lag lag_s                                         -> a(t)
    dv/dt = a - drag_per_s * v                                         (drag optional)

The model is simulated on a 2 ms grid (the lag and the drag with their exact zero-order-hold
discretisation, the jerk limit exactly between setpoints) over *fit windows* (each step plus
1.5 s after it, the chirp in 2.5 s pieces; from ``LOG.segments.json`` when present, else
detected from the setpoints). In each window the model velocity starts from the measured one
(re-anchoring), and the parameters shared by all windows of an axis minimise the velocity
prediction error (``scipy.optimize.least_squares``). Extra terms (drag, jerk limit, clamp) are
added one at a time, the best first, and kept only when they cut the RMS error by more than
``KEEP_GAIN`` (10 %).

Clocks: setpoints carry the ground station's send stamp (tlog ``time_us``); telemetry samples
are placed on the vehicle's own ``time_boot_ms``, mapped to the tlog clock per fit window by the
lower envelope of ``arrival - time_boot_ms`` (nothing arrives before it is sent). Setpoints are
then expressed on the vehicle clock, so fitted times are in vehicle seconds (PX4 SIH's
simulated clock runs 1-8 % slower than the wall clock).

Axes: fitted in the log's NED axes, reported in the mission's ENU order (x = East, y = North,
z = Up). The parameters do not change sign between the two frames.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.errors import UserError

G = 9.80665
#: Simulation grid, seconds.
DT = 0.004
#: The model runs this long before each window so that its filters start in their steady state.
WARMUP_S = 1.0
#: A step's window runs this long after the step ends.
AFTER_STEP_S = 1.5
#: A chirp (or a stretch of detected activity) is cut into windows of this length.
CHUNK_S = 2.5
#: An extra model term is kept only if it reduces the RMS velocity error by more than this.
KEEP_GAIN = 0.10
#: Refuse a vehicle whose commanded acceleration std is below this on every axis (m/s^2).
MIN_COMMAND_STD = 0.3
#: ... or whose measured velocity std is below this on every axis (m/s).
MIN_VELOCITY_STD = 0.05
#: A clamp is rejected when the measured acceleration exceeds it by more than this fraction.
CLAMP_EXCESS = 0.10
#: An axis fitted on fewer windows than this is flagged unreliable.
MIN_WINDOWS = 3
#: A window is dropped if its telemetry or its setpoints pause longer than this.
MAX_SAMPLE_GAP_S = 0.25
#: Detected windows: a setpoint jump above this starts a step (m/s^2) ...
STEP_JUMP = 1.0
#: ... and a stretch is active if its command spans more than this peak to peak (m/s^2).
ACTIVE_PTP = 1.0
#: Detected windows do not start within this long after arming (motor spool-up).
SPOOL_UP_S = 2.0
#: type_mask bits: ignore afx, afy, afz; accelerations are forces.
IGNORE_ACCEL = 0x1C0
FORCE_SETPOINT = 0x200
#: NED index of each reported ENU axis (x = East, y = North, z = Up).
ENU_FROM_NED = (1, 0, 2)
AXIS_NAMES = ("x", "y", "z")
NED_NAMES = ("N", "E", "D")
#: Bounds of the parameters (s, s, 1/s, m/s^3, m/s^2).
BOUNDS = {
    "dead_time_s": (0.0, 0.4),
    "lag_s": (0.003, 0.8),
    "drag_per_s": (0.0, 5.0),
    "jerk_max": (0.3, 150.0),
    "a_max": (0.2, 40.0),
}
EXTRAS = ("drag_per_s", "jerk_max", "a_max")


# --- data -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisFit:
    """The fitted response of one axis (ENU name). ``None``: not fitted or not kept."""

    axis: str
    dead_time_s: float | None
    lag_s: float | None
    drag_per_s: float | None  # 0.0 when the fit without drag was kept
    jerk_max: float | None
    a_max: float | None  # the clamp, when identified
    a_peak: float | None  # largest acceleration measured in the windows (99th pct of |dv/dt + drag v|)
    r2: float | None
    rmse: float | None
    samples: int
    windows: int
    terms: tuple[str, ...] = ()
    #: RMS error (m/s) of every model tried, by its extra terms ("base", "drag_per_s", ...).
    tried: dict[str, float] = field(default_factory=dict)
    #: The fitted model on the windows not used for fitting (the chirp), if any.
    validation_r2: float | None = None
    validation_rmse: float | None = None
    note: str = ""

    @property
    def fitted(self) -> bool:
        return self.dead_time_s is not None

    @property
    def delay_s(self) -> float | None:
        """dead_time_s + lag_s: the mean delay, much better determined than its split."""
        return None if self.dead_time_s is None else self.dead_time_s + (self.lag_s or 0.0)

    def as_dict(self) -> dict[str, Any]:
        return {
            "dead_time_s": _round(self.dead_time_s, 4),
            "lag_s": _round(self.lag_s, 4),
            "delay_s": _round(self.delay_s, 4),
            "drag_per_s": _round(self.drag_per_s, 3),
            "jerk_max": _round(self.jerk_max, 2),
            "a_max": _round(self.a_max, 2),
            "a_peak": _round(self.a_peak, 2),
            "r2": _round(self.r2, 4),
            "rmse": _round(self.rmse, 4),
            "samples": self.samples,
            "windows": self.windows,
            "terms": list(self.terms),
            "tried_rmse": {k: round(v, 4) for k, v in self.tried.items()},
            "validation_r2": _round(self.validation_r2, 4),
            "validation_rmse": _round(self.validation_rmse, 4),
            "note": self.note,
        }


@dataclass(frozen=True)
class VehicleFit:
    """One vehicle's response, per axis in ENU order (x = East, y = North, z = Up).

    Array attributes hold NaN where an axis was not fitted (``a_max``: no clamp identified);
    ``jerk_max`` is a tuple of floats or None.
    """

    sysid: int
    axes: tuple[AxisFit, AxisFit, AxisFit]
    clock: str
    #: What each axis' data were for the figure: (t, measured v, predicted v) per window, ENU.
    traces: tuple[Sequence[tuple[NDArray, NDArray, NDArray]], ...] = field(default=((), (), ()), repr=False)

    def _arr(self, name: str) -> NDArray[np.float64]:
        return np.array([np.nan if getattr(a, name) is None else getattr(a, name) for a in self.axes])

    @property
    def dead_time_s(self) -> NDArray[np.float64]:
        return self._arr("dead_time_s")

    @property
    def lag_s(self) -> NDArray[np.float64]:
        return self._arr("lag_s")

    @property
    def drag_per_s(self) -> NDArray[np.float64]:
        return self._arr("drag_per_s")

    @property
    def a_max(self) -> NDArray[np.float64]:
        return self._arr("a_max")

    @property
    def r2(self) -> NDArray[np.float64]:
        return self._arr("r2")

    @property
    def rmse(self) -> NDArray[np.float64]:
        return self._arr("rmse")

    @property
    def samples(self) -> NDArray[np.int64]:
        return np.array([a.samples for a in self.axes], dtype=np.int64)

    @property
    def jerk_max(self) -> tuple[float | None, float | None, float | None]:
        return tuple(a.jerk_max for a in self.axes)  # type: ignore[return-value]

    @property
    def jerk_max_xy(self) -> float | None:
        """The horizontal jerk limit (mean of the horizontal axes that have one)."""
        js = [j for j in self.jerk_max[:2] if j is not None]
        return float(np.mean(js)) if js else None

    @property
    def a_max_xy(self) -> float | None:
        """The horizontal clamp, when both horizontal axes show one (their mean)."""
        ams = [a.a_max for a in self.axes[:2] if a.a_max is not None]
        return float(np.mean(ams)) if len(ams) == 2 else None

    @property
    def tilt_max_deg(self) -> float | None:
        """Tilt limit implied by the horizontal clamp: atan(a_max / g)."""
        a = self.a_max_xy
        return None if a is None else math.degrees(math.atan(a / G))

    def response(self) -> dict[str, Any]:
        """The ``[vehicles.response]`` keys of a mission (ENU lists); unknown axes are NaN."""
        out: dict[str, Any] = {
            "dead_time_s": [_round(v, 3) for v in self.dead_time_s.tolist()],
            "lag_s": [_round(v, 3) for v in self.lag_s.tolist()],
            "drag_per_s": [_round(v, 2) for v in self.drag_per_s.tolist()],
        }
        if self.jerk_max_xy is not None:
            out["jerk_max"] = round(self.jerk_max_xy, 2)
        if self.tilt_max_deg is not None:
            out["tilt_max_deg"] = round(self.tilt_max_deg, 1)
        return out

    def as_dict(self) -> dict[str, Any]:
        return {
            "sysid": self.sysid,
            "clock": self.clock,
            "response": self.response(),
            "axes": {a.axis: a.as_dict() for a in self.axes},
        }


def _round(v: float | None, nd: int) -> float | None:
    if v is None or not np.isfinite(v):
        return None
    return round(float(v), nd)


@dataclass
class Window:
    """One fit window of one axis, on the vehicle clock, ready to simulate."""

    axis: int  # NED index
    kind: str
    t0: float  # grid start (vehicle clock, s)
    u: NDArray[np.float64]  # commanded acceleration on the grid (zero-order hold)
    # Hold intervals for the exact jerk limiter: grid index where each setpoint takes over,
    # and the setpoint values.
    hold_start: NDArray[np.float64]  # fractional grid index of each setpoint, first <= 0
    hold_u: NDArray[np.float64]
    anchor: float  # fractional grid index of the anchor sample
    v0: float
    pos: NDArray[np.float64]  # fractional grid indices of the measured samples after the anchor
    v: NDArray[np.float64]  # measured velocity there
    t_meas: NDArray[np.float64]  # their times, s (vehicle clock)


# --- the model ------------------------------------------------------------------------------


@dataclass
class Batch:
    """Windows of one axis padded to a common length, for vectorised simulation."""

    windows: list[Window]
    u: NDArray[np.float64]  # (W, L)
    hold_dur: NDArray[np.float64]  # (W, K) seconds each setpoint is held
    hold_u: NDArray[np.float64]  # (W, K)
    grid_hold: NDArray[np.int64]  # (W, L) the hold interval of each grid point
    grid_since: NDArray[np.float64]  # (W, L) seconds since that interval started
    anchor_i: NDArray[np.int64]  # (W,)
    anchor_f: NDArray[np.float64]
    v0: NDArray[np.float64]
    rows: NDArray[np.int64]  # flat measurement samples: window, grid index, fraction
    idx: NDArray[np.int64]
    frac: NDArray[np.float64]
    v: NDArray[np.float64]

    @classmethod
    def of(cls, windows: list[Window]) -> Batch:
        W = len(windows)
        L = max(len(w.u) for w in windows) + 2
        K = max(len(w.hold_u) for w in windows)
        u = np.zeros((W, L))
        hold_dur = np.zeros((W, K))
        hold_u = np.zeros((W, K))
        grid_hold = np.zeros((W, L), dtype=np.int64)
        grid_since = np.zeros((W, L))
        n = np.arange(L, dtype=float) + 0.5  # cell midpoints: the jerk-limited command there
        for i, w in enumerate(windows):
            u[i, : len(w.u)] = w.u
            u[i, len(w.u) :] = w.u[-1]
            k = len(w.hold_u)
            starts = np.append(w.hold_start, np.inf)
            hold_u[i, :k] = w.hold_u
            hold_u[i, k:] = w.hold_u[-1]
            d = np.diff(np.maximum(starts, 0.0)) * DT
            hold_dur[i, :k] = np.where(np.isfinite(d), d, 0.0)
            j = np.clip(np.searchsorted(w.hold_start, n, side="right") - 1, 0, k - 1)
            grid_hold[i] = j
            grid_since[i] = (n - np.maximum(w.hold_start[j], 0.0)) * DT
        rows = np.concatenate([np.full(len(w.pos), i) for i, w in enumerate(windows)])
        pos = np.concatenate([w.pos for w in windows])
        anchor = np.array([w.anchor for w in windows])
        return cls(
            windows=windows,
            u=u,
            hold_dur=hold_dur,
            hold_u=hold_u,
            grid_hold=grid_hold,
            grid_since=grid_since,
            anchor_i=np.floor(anchor).astype(np.int64),
            anchor_f=anchor - np.floor(anchor),
            v0=np.array([w.v0 for w in windows]),
            rows=rows,
            idx=np.floor(pos).astype(np.int64),
            frac=pos - np.floor(pos),
            v=np.concatenate([w.v for w in windows]),
        )

    @property
    def samples(self) -> int:
        return len(self.v)


def _lowpass(x: NDArray[np.float64], alpha: float) -> NDArray[np.float64]:
    """y[n+1] = alpha y[n] + (1 - alpha) x[n], y[0] = x[0], along axis 1."""
    from scipy.signal import lfilter

    x0 = x[:, :1]
    return lfilter([0.0, 1.0 - alpha], [1.0, -alpha], x - x0, axis=1) + x0


def _delay(x: NDArray[np.float64], k: int) -> NDArray[np.float64]:
    """``x`` delayed by ``k >= 0`` grid steps along axis 1, its first value held before."""
    if k <= 0:
        return x
    out = np.empty_like(x)
    k = min(k, x.shape[1])
    out[:, :k] = x[:, :1]
    out[:, k:] = x[:, : x.shape[1] - k]
    return out


def _accel(batch: Batch, p: dict[str, float]) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
    """Model acceleration ``a`` at the grid points ``(W, L)``, the drag decay per step ``beta``
    and a particular velocity response ``S`` (any solution of the velocity recursion: the
    anchor fixes the homogeneous part)."""
    from scipy.signal import lfilter

    J = p.get("jerk_max")
    if J is not None:
        # Exact rate limiter of a piecewise-constant input: state at each setpoint change.
        K = batch.hold_u.shape[1]
        y = np.empty((batch.u.shape[0], K + 1))
        y[:, 0] = batch.hold_u[:, 0]
        for k in range(K):
            step = J * batch.hold_dur[:, k]
            y[:, k + 1] = y[:, k] + np.clip(batch.hold_u[:, k] - y[:, k], -step, step)
        yk = np.take_along_axis(y, batch.grid_hold, axis=1)
        uk = np.take_along_axis(batch.hold_u, batch.grid_hold, axis=1)
        lim = J * batch.grid_since
        x = yk + np.clip(uk - yk, -lim, lim)
    else:
        x = batch.u
    A = p.get("a_max")
    if A is not None:
        x = np.clip(x, -A, A)
    # Dead time: fractional shift by D / DT grid steps (linear interpolation).
    s = p["dead_time_s"] / DT
    k = math.floor(s)
    f = s - k
    x0 = _delay(x, k)
    xd = x0 + f * (_delay(x0, 1) - x0) if f > 0 else x0
    a = _lowpass(xd, math.exp(-DT / p["lag_s"]))
    c = p.get("drag_per_s") or 0.0
    if c > 1e-9:
        beta = math.exp(-c * DT)
        gain = (1.0 - beta) / c
    else:
        beta, gain = 1.0, DT
    # Trapezoidal integral of a over each cell: S[n] = beta S[n-1] + gain (a[n-1] + a[n]) / 2.
    S = lfilter([0.5 * gain, 0.5 * gain], [1.0, -beta], a, axis=1)
    return a, beta, S


def _at(S: NDArray[np.float64], rows: NDArray[np.int64], idx: NDArray[np.int64],
        frac: NDArray[np.float64]) -> NDArray[np.float64]:
    i1 = np.minimum(idx + 1, S.shape[1] - 1)
    return (1.0 - frac) * S[rows, idx] + frac * S[rows, i1]


def simulate(batch: Batch, p: dict[str, float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Model acceleration and velocity on the grid, ``(W, L)`` each (velocity valid from the
    anchor on): ``v(n) = beta^(n - na) (v0 - S(na)) + S(n)``."""
    a, beta, S = _accel(batch, p)
    W, L = a.shape
    S_a = _at(S, np.arange(W), batch.anchor_i, batch.anchor_f)
    na = batch.anchor_i + batch.anchor_f
    decay = beta ** np.maximum(np.arange(L)[None, :] - na[:, None], 0.0)
    return a, decay * (batch.v0 - S_a)[:, None] + S


def predict(batch: Batch, p: dict[str, float]) -> NDArray[np.float64]:
    """Model velocity at the measured samples (flat, as ``batch.v``)."""
    _, beta, S = _accel(batch, p)
    W = S.shape[0]
    S_a = _at(S, np.arange(W), batch.anchor_i, batch.anchor_f)
    na = batch.anchor_i + batch.anchor_f
    steps = batch.idx + batch.frac - na[batch.rows]
    decay = beta**steps if beta < 1.0 else 1.0
    return decay * (batch.v0 - S_a)[batch.rows] + _at(S, batch.rows, batch.idx, batch.frac)


def _fit(
    batch: Batch, names: tuple[str, ...], start: dict[str, float]
) -> tuple[dict[str, float], float]:
    from scipy.optimize import least_squares

    lo = np.array([BOUNDS[n][0] for n in names])
    hi = np.array([BOUNDS[n][1] for n in names])
    x0 = np.clip(np.array([start[n] for n in names]), lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))

    def resid(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return predict(batch, dict(zip(names, x.tolist(), strict=True))) - batch.v

    sol = least_squares(resid, x0, bounds=(lo, hi), x_scale=np.maximum(np.abs(x0), 0.02),
                        diff_step=1e-3, max_nfev=200)
    p = dict(zip(names, sol.x.tolist(), strict=True))
    rmse = float(np.sqrt(np.mean(sol.fun**2)))
    return p, rmse


def _rmse(batch: Batch, p: dict[str, float]) -> float:
    return float(np.sqrt(np.mean((predict(batch, p) - batch.v) ** 2)))


def fit_axis(batch: Batch, keep_gain: float = KEEP_GAIN) -> tuple[dict[str, float], dict[str, float]]:
    """Fit the base model (dead time, lag), then add extra terms one at a time while the best
    one cuts the RMS error by more than ``keep_gain``. Returns (parameters, rmse per model)."""
    # Coarse start on the base model.
    best = (np.inf, 0.1, 0.1)
    for D in np.arange(0.0, 0.31, 0.04):
        for tau in (0.02, 0.06, 0.15, 0.4):
            e = _rmse(batch, {"dead_time_s": float(D), "lag_s": tau})
            if e < best[0]:
                best = (e, float(D), tau)
    p, rmse = _fit(batch, ("dead_time_s", "lag_s"), {"dead_time_s": best[1], "lag_s": best[2]})
    tried = {"base": rmse}
    terms: list[str] = []
    u_peak = float(np.max(np.abs(batch.u)))
    while True:
        cands = []
        for extra in EXTRAS:
            if extra in terms:
                continue
            names = ("dead_time_s", "lag_s", *terms, extra)
            starts = {
                "drag_per_s": [1.0],
                "jerk_max": [4.0, 20.0],
                "a_max": [0.5 * u_peak, 0.85 * u_peak],
            }[extra]
            fits = [_fit(batch, names, {**p, extra: s0}) for s0 in starts]
            q, e = min(fits, key=lambda t: t[1])
            tried["+".join([*terms, extra])] = e
            if extra == "a_max" and not _plausible_clamp(batch, q, u_peak):
                continue
            cands.append((e, extra, q))
        if not cands:
            break
        e, extra, q = min(cands, key=lambda t: t[0])
        if e < (1.0 - keep_gain) * rmse:
            terms.append(extra)
            p, rmse = q, e
        else:
            break
    return p, tried


def _plausible_clamp(batch: Batch, p: dict[str, float], u_peak: float) -> bool:
    """A clamp the commands never reach is no clamp; nor is one the vehicle is seen to exceed
    (a soft saturation, e.g. ArduCopter's jerk-limited shaping, can mimic a clamp)."""
    A = p["a_max"]
    if 0.98 * u_peak <= A:
        return False
    return measured_accel_peak(batch, p.get("drag_per_s", 0.0)) <= (1.0 + CLAMP_EXCESS) * A


def measured_accel_peak(batch: Batch, drag_per_s: float = 0.0) -> float:
    """Largest acceleration the vehicle reached (99th percentile of |dv/dt + drag v|, central
    differences of the measured velocity over +-2 samples)."""
    peaks = []
    for w in batch.windows:
        if len(w.v) < 6:
            continue
        t, v = w.t_meas, w.v
        a = (v[4:] - v[:-4]) / (t[4:] - t[:-4]) + drag_per_s * v[2:-2]
        peaks.append(np.abs(a))
    return float(np.percentile(np.concatenate(peaks), 99)) if peaks else float("nan")


# --- reading the log ------------------------------------------------------------------------


@dataclass
class VehicleData:
    sysid: int
    sp_t: NDArray[np.float64]  # setpoint send stamps, s (tlog clock)
    sp_a: NDArray[np.float64]  # (n, 3) commanded acceleration, NED
    lp_w: NDArray[np.float64]  # LOCAL_POSITION_NED arrival stamps, s
    lp_b: NDArray[np.float64]  # its time_boot_ms, s
    lp_v: NDArray[np.float64]  # (n, 3) velocity NED
    armed_at: list[float]


def _load_log(log_or_path: Any) -> Any:
    from gcs_ptpf.tlog import TelemetryLog, read_tlog

    if isinstance(log_or_path, TelemetryLog):
        return log_or_path
    return read_tlog(log_or_path)


def accel_setpoint_mask(type_mask: NDArray[np.integer]) -> NDArray[np.bool_]:
    """Setpoints whose acceleration fields are used (and are not forces)."""
    m = type_mask.astype(np.int64)
    return ((m & IGNORE_ACCEL) == 0) & ((m & FORCE_SETPOINT) == 0)


def vehicle_data(log: Any, sysid: int) -> VehicleData:
    """Setpoints sent to ``sysid`` and its LOCAL_POSITION_NED; UserError naming what is missing."""
    sp = log.table("SET_POSITION_TARGET_LOCAL_NED")
    sp = sp.select(sp["target_system"] == sysid)
    if len(sp) == 0:
        raise UserError(f"{log.name}: no SET_POSITION_TARGET_LOCAL_NED sent to vehicle {sysid}")
    use = accel_setpoint_mask(sp["type_mask"])
    if not use.any():
        masks = ", ".join(str(m) for m in np.unique(sp["type_mask"]).tolist()[:5])
        raise UserError(
            f"{log.name}: vehicle {sysid}: no acceleration setpoints (type_mask {masks} ignore "
            "afx/afy/afz); identify needs acceleration-only setpoints such as type_mask 3135"
        )
    sp = sp.select(use)
    frames = set(np.unique(sp["coordinate_frame"]).tolist())
    if not frames <= {1}:
        raise UserError(
            f"{log.name}: vehicle {sysid}: setpoints in coordinate frame(s) {sorted(frames)}; "
            "identify needs MAV_FRAME_LOCAL_NED (1)"
        )
    order = np.argsort(sp.time_us, kind="stable")
    sp_t = sp.time_us[order] / 1e6
    sp_a = np.column_stack([sp["afx"], sp["afy"], sp["afz"]]).astype(float)[order]
    lp = log.table("LOCAL_POSITION_NED", sysid=sysid)
    if len(lp) == 0:
        raise UserError(f"{log.name}: vehicle {sysid} sent no LOCAL_POSITION_NED (velocity needed)")
    order = np.argsort(lp.record, kind="stable")
    hb = log.table("HEARTBEAT", sysid=sysid)
    armed = (hb["base_mode"].astype(np.int64) & 0x80) != 0
    armed_at = (hb.time_us[1:][armed[1:] & ~armed[:-1]] / 1e6).tolist()
    return VehicleData(
        sysid=sysid,
        sp_t=sp_t,
        sp_a=sp_a,
        lp_w=lp.time_us[order] / 1e6,
        lp_b=lp["time_boot_ms"][order].astype(np.int64) / 1e3,
        lp_v=np.column_stack([lp["vx"], lp["vy"], lp["vz"]]).astype(float)[order],
        armed_at=armed_at,
    )


def _segments_file(log: Any) -> Path | None:
    path = getattr(log, "path", None)
    if path is None:
        return None
    p = Path(str(path) + ".segments.json")
    return p if p.is_file() else None


def windows_from_segments(doc: dict[str, Any], sysid: int) -> list[tuple[int, str, float, float]]:
    """(NED axis, kind, wall start, wall end) of the steps and chirp pieces of a schedule."""
    if int(doc.get("sysid", sysid)) != sysid:
        return []
    out: list[tuple[int, str, float, float]] = []
    for s in doc.get("segments", []):
        kind, axis = s.get("kind"), int(s.get("axis", -1))
        if axis not in (0, 1, 2):
            continue
        t0, t1 = float(s["t_start"]), float(s["t_end"])
        if kind == "step":
            out.append((axis, "step", t0, t1 + AFTER_STEP_S))
        elif kind == "chirp":
            n = max(1, round((t1 - t0) / CHUNK_S))
            edges = np.linspace(t0, t1, n + 1).tolist()
            out.extend((axis, "chirp", a, b) for a, b in itertools.pairwise(edges))
    return out


def detect_windows(data: VehicleData) -> list[tuple[int, str, float, float]]:
    """Windows from the setpoints alone: a window after each step (a jump of the command after
    a quiet second), and 2.5 s pieces of any other stretch where the command varies."""
    out: list[tuple[int, str, float, float]] = []
    t = data.sp_t
    not_before = [a + SPOOL_UP_S for a in data.armed_at]

    def spooling(t0: float) -> bool:
        return any(a - SPOOL_UP_S <= t0 < a for a in not_before)

    for axis in range(3):
        u = data.sp_a[:, axis]
        jumps = np.flatnonzero(np.abs(np.diff(u)) > STEP_JUMP) + 1
        onsets = [int(j) for k, j in enumerate(jumps) if k == 0 or t[j] - t[jumps[k - 1]] > 1.0]
        covered: list[tuple[float, float]] = []
        for k, j in enumerate(onsets):
            t0 = t[j] - 0.1
            t1 = t[j] + CHUNK_S
            if k + 1 < len(onsets):
                t1 = min(t1, t[onsets[k + 1]] - 0.1)
            if t1 - t0 > 0.8 and not spooling(t0):
                out.append((axis, "step", float(t0), float(t1)))
                covered.append((t0, t1))
        # Tile the rest.
        edges = np.arange(t[0], t[-1] - CHUNK_S / 2, CHUNK_S)
        for t0 in edges:
            t1 = t0 + CHUNK_S
            if any(a < t1 and t0 < b for a, b in covered) or spooling(t0):
                continue
            sel = (t >= t0) & (t < t1)
            if sel.sum() > 10 and np.ptp(u[sel]) > ACTIVE_PTP:
                out.append((axis, "active", float(t0), float(t1)))
    return out


def _lower_envelope(x: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[float, float]:
    """Line ``y = a + c x`` below every point, closest on average (an LP: the lower convex hull
    edge above the mean of x)."""
    from scipy.optimize import linprog

    xm = float(np.mean(x))
    xc = x - xm
    # maximise sum(a + c xc) = n a  (sum xc = 0)  s.t.  a + c xc_i <= y_i
    res = linprog(c=[-1.0, 0.0], A_ub=np.column_stack([np.ones_like(xc), xc]), b_ub=y,
                  bounds=[(None, None), (-0.5, 0.5)], method="highs")
    if not res.success:
        return float(np.min(y)), 0.0
    a, c = res.x
    return float(a - c * xm), float(c)


def build_window(
    data: VehicleData, axis: int, kind: str, w0: float, w1: float, clock: str = "boot"
) -> Window | None:
    """The window ``[w0, w1]`` (tlog clock) of one NED axis on the vehicle clock, or None when
    its data are incomplete."""
    sel = (data.lp_w >= w0 - 2.0) & (data.lp_w <= w1 + 2.0)
    if sel.sum() < 20:
        return None
    w, b = data.lp_w[sel], data.lp_b[sel]
    if clock == "boot":
        if np.any(np.diff(b) <= 0):
            keep = np.concatenate(([True], np.diff(b) > 0))
            if np.any(np.diff(b) < -1.0):  # a reboot inside: skip the window
                return None
            w, b = w[keep], b[keep]
            vv = data.lp_v[sel][keep]
        else:
            vv = data.lp_v[sel]
        a, c = _lower_envelope(b, w - b)
        # tlog clock -> vehicle clock: w = b (1 + c) + a
        def to_vehicle(x: NDArray[np.float64] | float) -> Any:
            return (np.asarray(x) - a) / (1.0 + c)

        tm = b
    else:  # arrival stamps as sample times
        vv = data.lp_v[sel]

        def to_vehicle(x: NDArray[np.float64] | float) -> Any:
            return np.asarray(x)

        tm = w
        order = np.argsort(tm, kind="stable")
        tm, vv = tm[order], vv[order]
    ts = to_vehicle(data.sp_t)
    b0, b1 = float(to_vehicle(w0)), float(to_vehicle(w1))
    g0 = b0 - WARMUP_S
    n = math.ceil((b1 - g0) / DT) + 1
    grid = g0 + DT * np.arange(n)
    js = np.searchsorted(ts, grid, side="right") - 1
    if js[0] < 0:
        return None
    # Setpoints must not pause inside the window (nor in the warm-up).
    inside = (ts >= g0) & (ts <= b1)
    tsi = np.concatenate(([g0], ts[inside], [b1]))
    if np.max(np.diff(tsi)) > MAX_SAMPLE_GAP_S:
        return None
    u_all = data.sp_a[:, axis]
    first = int(js[0])
    last = int(np.searchsorted(ts, g0 + n * DT, side="right") - 1)
    hold_u = u_all[first : last + 1]
    hold_start = (ts[first : last + 1] - g0) / DT
    hold_start[0] = min(hold_start[0], 0.0)
    # The command on the grid is its mean over each cell [t_n, t_n + DT) (exact integral of the
    # held setpoints), so that a setpoint is not shifted to the next grid point.
    hs = np.maximum(hold_start, 0.0) * DT
    edges = DT * np.arange(n + 1)
    j = np.clip(np.searchsorted(hs, edges, side="right") - 1, 0, len(hs) - 1)
    U0 = np.concatenate(([0.0], np.cumsum(hold_u[:-1] * np.diff(hs))))
    U = U0[j] + hold_u[j] * (edges - hs[j])
    u = np.diff(U) / DT
    m = (tm >= b0) & (tm <= b1)
    if m.sum() < 10:
        return None
    tmm, vm = tm[m], vv[m, axis]
    if np.max(np.diff(np.concatenate(([b0], tmm, [b1])))) > MAX_SAMPLE_GAP_S:
        return None
    pos = (tmm - g0) / DT
    return Window(
        axis=axis,
        kind=kind,
        t0=g0,
        u=u,
        hold_start=hold_start,
        hold_u=hold_u,
        anchor=float(pos[0]),
        v0=float(vm[0]),
        pos=pos[1:],
        v=vm[1:],
        t_meas=tmm[1:],
    )


# --- identify -------------------------------------------------------------------------------


def excitation(data: VehicleData) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per NED axis: std of the commanded acceleration, and of the measured velocity while
    setpoints were being sent."""
    on = (data.lp_w >= data.sp_t[0]) & (data.lp_w <= data.sp_t[-1])
    vstd = data.lp_v[on].std(axis=0) if on.sum() > 1 else np.zeros(3)
    return data.sp_a.std(axis=0), vstd


def _check_excitation(log_name: str, data: VehicleData) -> None:
    ustd, vstd = excitation(data)
    if float(ustd.max()) < MIN_COMMAND_STD:
        raise UserError(
            f"{log_name}: vehicle {data.sysid}: too little excitation to identify a response: "
            f"commanded acceleration std {ustd.max():.2f} m/s^2 (< {MIN_COMMAND_STD}) on every "
            "axis; fly acceleration steps or a chirp (a hover log cannot be identified)"
        )
    if float(vstd.max()) < MIN_VELOCITY_STD:
        raise UserError(
            f"{log_name}: vehicle {data.sysid}: too little excitation to identify a response: the "
            f"vehicle never moved (velocity std {vstd.max():.3f} m/s < {MIN_VELOCITY_STD} on every "
            "axis while setpoints were sent)"
        )


def _score(batch: Batch, p: dict[str, float]) -> tuple[float, float, NDArray[np.float64]]:
    """R^2 and RMS error of the predicted velocity over the batch's samples, and the prediction."""
    pred = predict(batch, p)
    err = pred - batch.v
    sst = float(np.sum((batch.v - batch.v.mean()) ** 2))
    r2 = 1.0 - float(np.sum(err**2)) / sst if sst > 0 else float("nan")
    return r2, float(np.sqrt(np.mean(err**2))), pred


def identify_vehicle(
    log: Any, sysid: int, segments: dict[str, Any] | None = None, clock: str = "boot",
    keep_gain: float = KEEP_GAIN,
) -> VehicleFit:
    data = vehicle_data(log, sysid)
    _check_excitation(log.name, data)
    ustd, vstd = excitation(data)
    specs = windows_from_segments(segments, sysid) if segments else []
    source = "segments"
    if not specs:
        specs = detect_windows(data)
        source = "detected"
    fits: dict[int, AxisFit] = {}
    traces: dict[int, list] = {}
    for axis in range(3):
        name = AXIS_NAMES[ENU_FROM_NED.index(axis)]
        built = [build_window(data, axis, kind, a, b, clock) for ax, kind, a, b in specs if ax == axis]
        wins = [w for w in built if w is not None]
        traces[axis] = []
        why = ""
        if ustd[axis] < MIN_COMMAND_STD or vstd[axis] < MIN_VELOCITY_STD:
            why = (f"too little excitation on {NED_NAMES[axis]} (command std {ustd[axis]:.2f} "
                   f"m/s^2, velocity std {vstd[axis]:.3f} m/s)")
        elif not wins:
            why = f"no usable fit window on {NED_NAMES[axis]}"
        if why:
            fits[axis] = AxisFit(name, None, None, None, None, None, None, None, None, 0, 0, note=why)
            continue
        # Fit on the steps (and detected stretches); a chirp only validates, unless it is
        # all there is.
        fit_wins = [w for w in wins if w.kind != "chirp"] or wins
        val_wins = [w for w in wins if w not in fit_wins]
        batch = Batch.of(fit_wins)
        p, tried = fit_axis(batch, keep_gain)
        r2, rmse, pred = _score(batch, p)
        val_r2 = val_rmse = None
        if val_wins:
            vb = Batch.of(val_wins)
            val_r2, val_rmse, vpred = _score(vb, p)
        sign = -1.0 if axis == 2 else 1.0
        for ws, pr in [(fit_wins, pred)] + ([(val_wins, vpred)] if val_wins else []):
            off = 0
            for w in ws:
                k = len(w.v)
                traces[axis].append((w.t_meas, sign * w.v, sign * pr[off : off + k]))
                off += k
        kinds = sorted({w.kind for w in fit_wins})
        note = f"fit on {len(fit_wins)} {'/'.join(kinds)} windows ({source})"
        if val_wins:
            note += f"; {len(val_wins)} chirp windows: R^2 {val_r2:.3f}, rmse {val_rmse:.3f} m/s"
        if len(fit_wins) < MIN_WINDOWS:
            note += f"; UNRELIABLE: fewer than {MIN_WINDOWS} windows"
        fits[axis] = AxisFit(
            axis=name,
            dead_time_s=p["dead_time_s"],
            lag_s=p["lag_s"],
            drag_per_s=p.get("drag_per_s", 0.0),
            jerk_max=p.get("jerk_max"),
            a_max=p.get("a_max"),
            a_peak=measured_accel_peak(Batch.of(wins), p.get("drag_per_s", 0.0)),
            r2=r2,
            rmse=rmse,
            samples=batch.samples,
            windows=len(fit_wins),
            terms=tuple(k for k in EXTRAS if k in p),
            tried=tried,
            validation_r2=val_r2,
            validation_rmse=val_rmse,
            note=note,
        )
    order = [ENU_FROM_NED[i] for i in range(3)]
    return VehicleFit(
        sysid=sysid,
        axes=tuple(fits[i] for i in order),  # type: ignore[arg-type]
        clock=clock,
        traces=tuple(traces[i] for i in order),
    )


def identify_response(
    log_or_path: Any, sysid: int | None = None, *, segments: Path | dict | bool | None = None,
    clock: str = "boot", keep_gain: float = KEEP_GAIN,
) -> dict[int, VehicleFit]:
    """Fit the response of every vehicle (or of ``sysid``) that received acceleration setpoints.

    ``segments``: a schedule (``LOG.segments.json`` content or path); None looks for one beside
    the log, False ignores it and detects the windows. Raises UserError when nothing can be
    identified (no setpoints, no LOCAL_POSITION_NED, too little excitation), naming why.
    """
    log = _load_log(log_or_path)
    if segments is None:
        p = _segments_file(log)
        segments = json.loads(p.read_text()) if p else False
    elif isinstance(segments, (str, Path)):
        segments = json.loads(Path(segments).read_text())
    seg_doc = segments if isinstance(segments, dict) else None
    if sysid is not None:
        return {sysid: identify_vehicle(log, sysid, seg_doc, clock, keep_gain)}
    sp = log.table("SET_POSITION_TARGET_LOCAL_NED")
    if len(sp) == 0:
        raise UserError(f"{log.name}: no SET_POSITION_TARGET_LOCAL_NED in the log (no setpoints to fit)")
    targets = sorted(set(sp["target_system"][accel_setpoint_mask(sp["type_mask"])].tolist()))
    if not targets:
        raise UserError(
            f"{log.name}: no acceleration setpoints (every SET_POSITION_TARGET_LOCAL_NED ignores "
            "afx/afy/afz)"
        )
    out: dict[int, VehicleFit] = {}
    errors: list[str] = []
    for s in targets:
        try:
            out[s] = identify_vehicle(log, s, seg_doc, clock, keep_gain)
        except UserError as exc:
            errors.append(str(exc))
    if not out:
        raise UserError(errors[0] if len(errors) == 1 else "; ".join(errors))
    return out


def response_toml(fit: VehicleFit) -> str:
    """The ``[vehicles.response]`` block for a mission."""
    r = fit.response()

    def fmt(vals: list[float | None]) -> str:
        return "[" + ", ".join("nan" if v is None else f"{v:g}" for v in vals) + "]"

    lines = [
        f"# vehicle {fit.sysid}, identified by gcs-ptpf identify (ENU: x = East, y = North, z = Up)",
        "[vehicles.response]",
        f"dead_time_s = {fmt(r['dead_time_s'])}",
        f"lag_s = {fmt(r['lag_s'])}",
        f"drag_per_s = {fmt(r['drag_per_s'])}",
    ]
    if "jerk_max" in r:
        lines.append(f"jerk_max = {r['jerk_max']:g}")
    if "tilt_max_deg" in r:
        lines.append(f"tilt_max_deg = {r['tilt_max_deg']:g}")
    missing = [a.axis for a in fit.axes if not a.fitted]
    if missing:
        lines.append(f"# nan: axis {', '.join(missing)} not identified (see the table); fill in before use")
    return "\n".join(lines)
