"""Setpoint decoding, PX4 flavour: SET_POSITION_TARGET_LOCAL_NED fields -> a checked target.

Pure functions of the message fields and the vehicle's heading; no state. :class:`Kin` is the
ground truth a vehicle's state machine sees, :class:`Setpoint` a decoded target in the vehicle's
local NED frame (NaN = not controlled).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from sitl_mock.mavdefs import (
    ACC_BITS,
    ACC_LIMIT,
    FORCE_BIT,
    FRAME_BODY_NED,
    FRAME_LOCAL_NED,
    POS_LIMIT,
    SP_BAD_FRAME,
    SP_EMPTY,
    SP_FORCE,
    SP_HUGE,
    SP_NAN,
    VEL_BITS,
    VEL_LIMIT,
    YAW_BIT,
    YAW_RATE_BIT,
    YAW_RATE_LIMIT,
)
from sitl_mock.wire import SetpointFields

#: Acceleration-only masks (position, velocity and yaw ignored; yaw rate ignored or used).
ACCEL_ONLY = 0x0C3F  # 3135
ACCEL_YAW_RATE = 0x043F  # 1087


class Kin(NamedTuple):
    """One vehicle's ground truth in the ENU mission frame, as the state machine sees it."""

    pos: NDArray[np.float64]
    vel: NDArray[np.float64]
    on_ground: bool
    yaw: float  # heading, NED convention (0 = north, clockwise), rad


class Setpoint(NamedTuple):
    """A decoded setpoint in the vehicle's local NED frame; NaN = not controlled."""

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    yaw: float
    yaw_rate: float
    type_mask: int
    frame: int
    accel_only: bool


def finite_within(values: tuple[float, ...], limit: float) -> str | None:
    for v in values:
        if v != v or v in (math.inf, -math.inf):
            return SP_NAN
        if abs(v) > limit:
            return SP_HUGE
    return None


def decode_px4_setpoint(f: SetpointFields, yaw: float) -> Setpoint | str:
    """PX4's reading of id 84 (``mavlink_receiver.cpp``), plus refusal of NaN/huge used fields."""
    m = f.type_mask
    nan = math.nan
    if m in (ACCEL_ONLY, ACCEL_YAW_RATE) and f.coordinate_frame == FRAME_LOCAL_NED:
        # The stream a formation ground station sends (MAVSDK's mask): the general path below
        # gives exactly this, in a quarter of the time.
        acc = (f.afx, f.afy, f.afz)
        bad = finite_within(acc, ACC_LIMIT)
        if m == ACCEL_YAW_RATE:
            bad = bad or finite_within((f.yaw_rate,), YAW_RATE_LIMIT)
        if bad:
            return bad
        return Setpoint((nan, nan, nan), (nan, nan, nan), acc, nan,
                        f.yaw_rate if m == ACCEL_YAW_RATE else nan, m, f.coordinate_frame, True)
    if f.coordinate_frame == FRAME_LOCAL_NED:
        pos = (nan if m & 1 else f.x, nan if m & 2 else f.y, nan if m & 4 else f.z)
        vel = (nan if m & 8 else f.vx, nan if m & 16 else f.vy, nan if m & 32 else f.vz)
        acc = (nan if m & 64 else f.afx, nan if m & 128 else f.afy, nan if m & 256 else f.afz)
        used_p = tuple(v for b, v in ((1, f.x), (2, f.y), (4, f.z)) if not m & b)
        used_v = tuple(v for b, v in ((8, f.vx), (16, f.vy), (32, f.vz)) if not m & b)
        used_a = tuple(v for b, v in ((64, f.afx), (128, f.afy), (256, f.afz)) if not m & b)
    elif f.coordinate_frame == FRAME_BODY_NED:
        # Body frame: position unsupported; velocity/acceleration all-or-nothing, rotated by yaw.
        c, s = math.cos(yaw), math.sin(yaw)
        pos = (nan, nan, nan)
        used_p = ()
        if m & VEL_BITS:
            vel = (nan, nan, nan)
            used_v = ()
        else:
            vel = (c * f.vx - s * f.vy, s * f.vx + c * f.vy, f.vz)
            used_v = (f.vx, f.vy, f.vz)
        if m & ACC_BITS:
            acc = (nan, nan, nan)
            used_a = ()
        else:
            acc = (c * f.afx - s * f.afy, s * f.afx + c * f.afy, f.afz)
            used_a = (f.afx, f.afy, f.afz)
    else:
        return SP_BAD_FRAME
    bad = (
        finite_within(used_p, POS_LIMIT)
        or finite_within(used_v, VEL_LIMIT)
        or finite_within(used_a, ACC_LIMIT)
    )
    yaw_sp = nan if m & YAW_BIT else f.yaw
    yaw_rate = nan if m & YAW_RATE_BIT else f.yaw_rate
    bad = bad or (None if m & YAW_BIT else finite_within((f.yaw,), 10.0 * math.pi))
    bad = bad or (None if m & YAW_RATE_BIT else finite_within((f.yaw_rate,), YAW_RATE_LIMIT))
    if bad:
        return bad
    has_acc = bool(used_a)
    if has_acc and m & FORCE_BIT:
        return SP_FORCE
    if not (used_p or used_v or used_a):
        return SP_EMPTY
    accel_only = len(used_a) == 3 and not used_p and not used_v
    return Setpoint(pos, vel, acc, yaw_sp, yaw_rate, m, f.coordinate_frame, accel_only)
