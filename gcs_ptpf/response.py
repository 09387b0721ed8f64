"""How a vehicle responds to a setpoint: the models the simulator, the check and ``tune`` share.

A multirotor does not apply a commanded acceleration at once. Measured on real autopilot SITL
(docs/response.md, ``gcs-ptpf identify``), between the acceleration the ground station sends and
the acceleration the vehicle shows there are, per axis:

* a **dead time** ``dead_time_s`` (transport, the autopilot's cycle, the attitude loop's start);
* a **first-order lag** ``lag_s`` (the attitude/thrust loop);
* **linear drag** ``drag_per_s`` that an acceleration setpoint does not compensate
  (``dv/dt = a - drag v``; PX4's SIH quad has ~1 /s);
* a **jerk limit** ``jerk_max`` on the horizontal demand (ArduCopter's PSC_JERK_XY);
* a **tilt limit** ``tilt_max_deg``: ``|a_xy| <= g tan(tilt)`` (ANGLE_MAX, MPC_TILTMAX_AIR);
* a **spool-up** ``spool_up_s`` after arming during which no thrust change is applied.

Velocity and position setpoints are tracked by the autopilot's own cascade, modelled by
:class:`OnboardGains` (PX4 ``PositionControl``: ``v_sp = K_p (p_sp - p) + v_ff``,
``a = K_v (v_sp - v) + K_i int(v_sp - v) + a_ff``; ArduPilot ``AC_PosControl`` likewise) whose
acceleration demand then goes through the same chain.

The chain, in order: jerk limit on the feed-forward -> onboard controller (velocity/position
modes) -> tilt and a_max clamp -> dead time -> first-order lag -> ``dv/dt = a - drag v + d``.
All in the ENU mission frame, per vehicle: the arrays are (N, ...) so each vehicle may have its own response.

``ideal`` is the paper's plant (1): the command acts at once. ``px4`` and ``ardupilot`` are fitted
to the shared step-and-chirp logs of PX4 v1.14 SIH and ArduCopter 4.7 SITL (default parameters).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

G = 9.80665

#: setpoint modes: what the ground station sends (SET_POSITION_TARGET_LOCAL_NED type masks)
SETPOINT_MODES = ("accel", "velocity+accel", "position+velocity+accel")
MODE_ACCEL, MODE_VELOCITY, MODE_POSITION = 0, 1, 2
TYPE_MASKS = {"accel": 3135, "velocity+accel": 3079, "position+velocity+accel": 3072}


def _vec3(v: Any) -> NDArray[np.float64]:
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        a = np.full(3, float(a))
    if a.shape != (3,):
        raise ValueError(f"expected 3 values (x, y, z), got {v!r}")
    return a


@dataclass(frozen=True)
class OnboardGains:
    """The autopilot's position/velocity cascade (used for velocity and position setpoints)."""

    pos_p: NDArray[np.float64] = field(default_factory=lambda: np.array([0.95, 0.95, 1.0]))
    vel_p: NDArray[np.float64] = field(default_factory=lambda: np.array([1.8, 1.8, 4.0]))
    vel_i: NDArray[np.float64] = field(default_factory=lambda: np.array([0.4, 0.4, 2.0]))

    def __post_init__(self) -> None:
        for name in ("pos_p", "vel_p", "vel_i"):
            a = _vec3(getattr(self, name))
            if not np.all(np.isfinite(a)) or np.any(a < 0):
                raise ValueError(f"onboard.{name} must be finite and >= 0, got {a.tolist()}")
            object.__setattr__(self, name, a)


@dataclass(frozen=True)
class ResponseModel:
    """One vehicle's response to setpoints (module doc). Per axis values are ENU ``[x, y, z]``."""

    name: str = "ideal"
    dead_time_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    lag_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    drag_per_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    jerk_max: float = math.inf  # m/s^3, horizontal demand
    tilt_max_deg: float = 90.0  # 90: no tilt limit beyond a_max
    spool_up_s: float = 0.0
    onboard: OnboardGains = field(default_factory=OnboardGains)

    def __post_init__(self) -> None:
        for name in ("dead_time_s", "lag_s", "drag_per_s"):
            a = _vec3(getattr(self, name))
            if not np.all(np.isfinite(a)) or np.any(a < 0):
                raise ValueError(f"{name} must be finite and >= 0 on every axis, got {a.tolist()}")
            object.__setattr__(self, name, a)
        if np.any(self.dead_time_s > 2.0):
            raise ValueError(f"dead_time_s must be <= 2 s, got {self.dead_time_s.tolist()}")
        if not self.jerk_max > 0:
            raise ValueError(f"jerk_max must be > 0 (inf: no limit), got {self.jerk_max!r}")
        if not 0 < self.tilt_max_deg <= 90:
            raise ValueError(f"tilt_max_deg must be in (0, 90], got {self.tilt_max_deg!r}")
        if not (math.isfinite(self.spool_up_s) and self.spool_up_s >= 0):
            raise ValueError(f"spool_up_s must be finite and >= 0, got {self.spool_up_s!r}")

    @property
    def is_ideal(self) -> bool:
        """Nothing between command and acceleration but a_max (the paper's plant)."""
        return (not self.dead_time_s.any() and not self.lag_s.any() and not self.drag_per_s.any()
                and math.isinf(self.jerk_max) and self.tilt_max_deg >= 90 and self.spool_up_s == 0)

    @property
    def a_xy_max(self) -> float:
        """Horizontal acceleration the tilt limit allows: ``g tan(tilt_max)``."""
        return math.inf if self.tilt_max_deg >= 90 else G * math.tan(math.radians(self.tilt_max_deg))

    def effective_delay(self) -> NDArray[np.float64]:
        """Dead time + lag per axis: the delay a low-frequency signal sees (the predictor's horizon)."""
        return self.dead_time_s + self.lag_s

    def with_lag(self, lag: float) -> ResponseModel:
        """This response with a first-order lag ``lag`` on every axis (the legacy ``vehicles.lag``)."""
        return replace(self, lag_s=np.full(3, float(lag)))

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "dead_time_s": self.dead_time_s.tolist(), "lag_s": self.lag_s.tolist(),
            "drag_per_s": self.drag_per_s.tolist(),
            "jerk_max": None if math.isinf(self.jerk_max) else self.jerk_max,
            "tilt_max_deg": self.tilt_max_deg, "spool_up_s": self.spool_up_s,
            "onboard": {"pos_p": self.onboard.pos_p.tolist(), "vel_p": self.onboard.vel_p.tolist(),
                        "vel_i": self.onboard.vel_i.tolist()},
        }


#: Named profiles (docs/response.md has the fits they come from).
PROFILES: dict[str, ResponseModel] = {
    "ideal": ResponseModel("ideal"),
    # PX4 v1.14 SIH quad: `gcs-ptpf identify tests/data/px4_sih_accel_steps.tlog` (docs/identify.md):
    # horizontal dead 111/125 ms + lag 52/31 ms (the sum is what the fit pins down: 156-163 ms),
    # SIH's linear drag 0.99 /s (0.88 vertically), vertical 0 + 69 ms; the vehicle climbs ~0.6 s
    # after arming. Onboard: PX4's MPC_XY_P, MPC_Z_P, MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC,
    # MPC_*_VEL_I_ACC defaults; MPC_TILTMAX_AIR 45 deg.
    "px4": ResponseModel(
        "px4",
        dead_time_s=np.array([0.118, 0.118, 0.01]),
        lag_s=np.array([0.042, 0.042, 0.06]),
        drag_per_s=np.array([0.99, 0.99, 0.88]),
        tilt_max_deg=45.0,
        spool_up_s=0.6,
        onboard=OnboardGains(np.array([0.95, 0.95, 1.0]), np.array([1.8, 1.8, 4.0]),
                             np.array([0.4, 0.4, 2.0])),
    ),
    # ArduCopter 4.7 SITL, default copter.parm (PSC_JERK_XY = 5, ANGLE_MAX = 3000 cdeg):
    # `gcs-ptpf identify tests/data/arducopter_default_accel_steps.tlog`: horizontal demand
    # ramped at 5.35 m/s^3, then dead + lag 83-85 ms; vertically a slow, rough fit (R^2 0.88:
    # dead 40 ms, lag 0.39 s, drag 0.41 /s); the 30 degree tilt limit (5.7 m/s^2) shows in the
    # ground-station run. Onboard: PSC_POSXY_P 1, PSC_VELXY_P 2, PSC_VELXY_I 1, PSC_POSZ_P 1,
    # PSC_VELZ_P 5.
    "ardupilot": ResponseModel(
        "ardupilot",
        dead_time_s=np.array([0.081, 0.081, 0.04]),
        lag_s=np.array([0.003, 0.003, 0.39]),
        drag_per_s=np.array([0.0, 0.0, 0.41]),
        jerk_max=5.35,
        tilt_max_deg=30.0,
        onboard=OnboardGains(np.array([1.0, 1.0, 1.0]), np.array([2.0, 2.0, 5.0]),
                             np.array([1.0, 1.0, 0.0])),
    ),
}


def profile(name: str) -> ResponseModel:
    """A named profile (``ideal``, ``px4``, ``ardupilot``); ValueError names the choices."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown response profile {name!r}; choose from {', '.join(PROFILES)}") from None


def override(base: ResponseModel, values: dict[str, Any]) -> ResponseModel:
    """``base`` with the given fields replaced (TOML keys = field names; ``onboard`` a table)."""
    kw: dict[str, Any] = {}
    for k, v in values.items():
        if k == "onboard":
            kw["onboard"] = replace(base.onboard, **{a: _vec3(b) for a, b in v.items()})
        elif k in ("dead_time_s", "lag_s", "drag_per_s"):
            kw[k] = _vec3(v)
        else:
            kw[k] = float(v)
    return replace(base, **kw)


# --- packed per-vehicle parameters for the kernels -------------------------------------------

#: columns of the (N, RESP_COLS) array the plant kernels read
COL_DEAD, COL_LAG, COL_DRAG, COL_POS_P, COL_VEL_P, COL_VEL_I = 0, 3, 6, 9, 12, 15
COL_JERK, COL_AXY, COL_SPOOL = 18, 19, 20
RESP_COLS = 21


def pack(models: list[ResponseModel]) -> NDArray[np.float64]:
    """Stack vehicles' responses into the (N, RESP_COLS) array of :func:`gcs_ptpf.plant.respond_kernel`."""
    out = np.zeros((len(models), RESP_COLS))
    for i, r in enumerate(models):
        out[i, COL_DEAD:COL_DEAD + 3] = r.dead_time_s
        out[i, COL_LAG:COL_LAG + 3] = r.lag_s
        out[i, COL_DRAG:COL_DRAG + 3] = r.drag_per_s
        out[i, COL_POS_P:COL_POS_P + 3] = r.onboard.pos_p
        out[i, COL_VEL_P:COL_VEL_P + 3] = r.onboard.vel_p
        out[i, COL_VEL_I:COL_VEL_I + 3] = r.onboard.vel_i
        out[i, COL_JERK] = r.jerk_max
        out[i, COL_AXY] = r.a_xy_max
        out[i, COL_SPOOL] = r.spool_up_s
    return out


def history_length(models: list[ResponseModel], physics_step: float) -> int:
    """Slots of the dead-time ring buffer at ``physics_step``: the longest dead time + 2."""
    dead = max((float(r.dead_time_s.max()) for r in models), default=0.0)
    return math.ceil(dead / physics_step) + 2
