"""Response profiles: how a mock vehicle answers its setpoints (onboard controller + airframe).

A profile is a flat set of numbers (a frozen dataclass) read from a small TOML file: the bundled
``ideal``, ``px4`` and ``ardupilot`` ones live in ``sitl_mock/profiles/*.toml``; any other file
with the same keys can be given (``sitl-mock --response FILE.toml``, ``MockSwarm(response=...)``).

- ``ideal``: the paper's vehicle: the commanded acceleration is applied at once (saturated at
  ``a_max``, optionally through a first-order lag, both from ``MockSwarm(plant=...)``), no dead
  time, no drag, no tilt or jerk limit; the onboard cascade has no integrator, no D term.
- ``px4``: PX4 v1.14 multicopter position control (``mc_pos_control``: MPC_* defaults) in front
  of a thrust-vector airframe fitted to PX4 SIH (dead time, tilt and thrust response, linear drag,
  MPC_TILTMAX_AIR, COM_SPOOLUP_TIME).
- ``ardupilot``: ArduCopter 4.x ``AC_PosControl`` defaults (PSC_*, jerk-shaped acceleration
  targets integrated into position/velocity targets, ANGLE_MAX) in front of an airframe fitted to
  ArduCopter SITL (``--model quad``).

Where each default number comes from is written in the TOML files; the fitted ones come from
``benchmarks/mock_vs_logs.py`` (see ``docs/mock.md``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PROFILE_DIR = Path(__file__).with_name("profiles")
BUILTIN = ("ideal", "px4", "ardupilot")


@dataclass(frozen=True)
class ResponseProfile:
    """One vehicle response. Times in s, rates in Hz, gains in SI units (1/s, 1/s^2 ...)."""

    name: str = "ideal"
    kind: str = "ideal"  # "ideal" (direct acceleration) or "airframe" (thrust-vector dynamics)
    # --- onboard controller (sitl_mock.control.ControlBank) ---
    ctrl_rate: float = 0.0  # position-controller rate; 0 = every physics step
    pos_p_xy: float = 0.95
    pos_p_z: float = 1.0
    vel_p_xy: float = 1.8
    vel_p_z: float = 4.0
    vel_i_xy: float = 0.0
    vel_i_z: float = 0.0
    vel_d_xy: float = 0.0
    vel_d_z: float = 0.0
    vel_i_max: float = 10.0  # integrator clamp per axis, m/s^2
    integrate_targets: bool = False  # ArduCopter: accel/vel-only targets integrate pos/vel targets
    jerk_xy: float = math.inf  # shaping of the acceleration target (PSC_JERK_XY), m/s^3
    jerk_z: float = math.inf  # (PSC_JERK_Z), m/s^3
    overspeed_up: float = 0.0  # ArduCopter: beyond this climb (m/s) the vertical jerk grows ...
    overspeed_dn: float = 0.0  # ... or this descent: x 2 v / v_max (calculate_overspeed_gain)
    vel_accel_xy: float = math.inf  # ArduCopter: a velocity target is approached at most at
    vel_accel_z: float = math.inf  # this acceleration, m/s^2 (shape_vel_accel; inf: not shaped)
    # --- airframe (sitl_mock.dynamics) ---
    a_max: float = math.nan  # ideal: norm saturation; NaN = MockSwarm(plant=...).a_max
    lag: float = math.nan  # ideal: first-order lag; NaN = MockSwarm(plant=...).lag
    tilt_max_deg: float = 90.0  # maximum tilt of the thrust vector
    tilt_ref_g: bool = False  # True: |a_xy| <= g tan(tilt) (ArduCopter); else <= f_z tan(tilt)
    thrust_min_g: float = 0.0  # specific thrust limits, in g (hover = 1)
    thrust_max_g: float = math.inf
    dead_time_xy: float = 0.0  # pure delay of the thrust-vector demand
    dead_time_z: float = 0.0
    tau_tilt: float = 0.0  # first-order tilt response (used when tilt_wn == 0)
    tilt_wn: float = 0.0  # second-order tilt response: natural frequency, rad/s (0: first order)
    tilt_zeta: float = 0.7
    tau_thrust: float = 0.0  # first-order response of the thrust magnitude (vertical)
    drag_xy: float = 0.0  # linear drag, 1/s (not compensated by an acceleration setpoint)
    drag_z: float = 0.0
    spoolup: float = 0.0  # s after arming with zero thrust (COM_SPOOLUP_TIME)

    @property
    def ideal(self) -> bool:
        return self.kind == "ideal"

    def with_plant(self, a_max: float, lag: float) -> ResponseProfile:
        """Fill the ideal profile's NaN ``a_max``/``lag`` from a plant's limits."""
        return dataclasses.replace(
            self,
            a_max=a_max if math.isnan(self.a_max) else self.a_max,
            lag=lag if math.isnan(self.lag) else self.lag,
        )


_FIELDS = {f.name: f for f in dataclasses.fields(ResponseProfile)}


def profile_from_dict(data: dict[str, Any], name: str = "custom") -> ResponseProfile:
    """A profile from a TOML table: unknown keys are refused, missing ones take the defaults."""
    values: dict[str, Any] = {"name": name}
    for key, value in data.items():
        if key not in _FIELDS:
            raise ValueError(f"response profile {name!r}: unknown key {key!r} "
                             f"(known: {', '.join(sorted(_FIELDS))})")
        if key in ("name", "kind"):
            values[key] = str(value)
        elif key in ("integrate_targets", "tilt_ref_g"):
            values[key] = bool(value)
        else:
            values[key] = float(value)
    p = ResponseProfile(**values)
    if p.kind not in ("ideal", "airframe"):
        raise ValueError(f"response profile {name!r}: kind must be 'ideal' or 'airframe'")
    return p


def load_profile(spec: str | Path | ResponseProfile) -> ResponseProfile:
    """``ideal``/``px4``/``ardupilot``, a TOML file path, or a profile (returned as is)."""
    if isinstance(spec, ResponseProfile):
        return spec
    s = str(spec)
    if s in BUILTIN:
        path = PROFILE_DIR / f"{s}.toml"
    else:
        path = Path(s)
        if not path.is_file():
            raise ValueError(f"unknown response profile {s!r}: expected one of "
                             f"{', '.join(BUILTIN)} or a TOML file")
    with path.open("rb") as fh:
        data = tomllib.load(fh)
    return profile_from_dict(data, name=str(data.get("name", path.stem)))


def default_profile_name(dialect: str) -> str:
    """The profile a vehicle gets when none is asked for: the autopilot it plays."""
    return "ardupilot" if dialect == "ardupilot" else "px4"


__all__ = ["BUILTIN", "ResponseProfile", "default_profile_name", "load_profile",
           "profile_from_dict"]
