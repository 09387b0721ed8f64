"""Acceptance: the real, independent MAVSDK (4.x native) flies a mock vehicle as a PX4.

MAVSDK runs on the wall clock (its command timeouts, its 20 Hz setpoint resend), so the swarm
runs in real time here (speedup 1) in a background thread. Durations are measured in the
mock's simulated time between the moments the test issues its commands, and the checks use
the rest state after braking, so the measurement does not depend on telemetry timing.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from sitl_mock import MockSwarm

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

pytestmark = [pytest.mark.network, pytest.mark.slow]


async def until(pred, timeout: float, step: float = 0.02) -> bool:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while loop.time() < end:
        if pred():
            return True
        await asyncio.sleep(step)
    return bool(pred())


async def sim_sleep(swarm: MockSwarm, seconds: float) -> float:
    """Sleep ``seconds`` of simulated time; returns the simulated time reached."""
    end = swarm.sim_time + seconds
    await until(lambda: swarm.sim_time >= end, timeout=seconds * 5 + 10, step=0.005)
    return swarm.sim_time


async def fly(swarm: MockSwarm) -> dict[str, float]:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict[str, float] = {}
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{swarm.send_port(0)}")
        drone = await m.first_autopilot(timeout_s=20)
        assert drone is not None, "MAVSDK found no autopilot"
        assert await drone.autopilot_type() == Autopilot.PX4
        assert await drone.get_system_id() == 1
        action = ActionAsync(drone)
        offboard = OffboardAsync(drone)
        tel = TelemetryAsync(drone)

        await action.arm()
        assert await until(lambda: swarm.vehicle(0).armed, 5)
        await action.takeoff()
        assert await until(lambda: swarm.vehicle(0).mode == "HOLD"
                           and swarm.truth().positions[0, 2] > 2.4, 20)
        assert await until(lambda: abs(swarm.truth().velocities[0, 2]) < 0.002, 15)

        await offboard.set_acceleration_ned(AccelerationNed(0.0, 0.0, 0.0))
        await offboard.start()
        assert await offboard.is_active()
        assert swarm.vehicle(0).mode == "OFFBOARD"
        await sim_sleep(swarm, 0.5)
        assert await tel.flight_mode() == FlightMode.OFFBOARD
        pv0 = await tel.position_velocity_ned()

        a = 1.0
        t0 = swarm.sim_time
        await offboard.set_acceleration_ned(AccelerationNed(a, 0.0, 0.0))
        await sim_sleep(swarm, 2.0)
        await offboard.set_acceleration_ned(AccelerationNed(0.0, 0.0, 0.0))
        t1 = swarm.sim_time
        await sim_sleep(swarm, 1.0)  # coast
        pv_coast = await tel.position_velocity_ned()
        t2 = swarm.sim_time
        await offboard.set_acceleration_ned(AccelerationNed(-a, 0.0, 0.0))
        await sim_sleep(swarm, t1 - t0)  # brake as long as it accelerated
        await offboard.set_acceleration_ned(AccelerationNed(0.0, 0.0, 0.0))
        t3 = swarm.sim_time
        await sim_sleep(swarm, 0.5)
        pv_rest = await tel.position_velocity_ned()

        T1, Tc, T2 = t1 - t0, t2 - t1, t3 - t2
        out.update(T1=T1, Tc=Tc, T2=T2)
        out["v_coast"] = pv_coast.velocity.north_m_s
        out["v_expected"] = a * T1
        # from rest: accelerate T1, coast Tc at a T1, brake T2
        out["dx"] = pv_rest.position.north_m - pv0.position.north_m
        out["dx_expected"] = a * T1 * T1 / 2 + a * T1 * Tc + a * T1 * T2 - a * T2 * T2 / 2
        out["v_rest"] = pv_rest.velocity.north_m_s
        out["dz"] = pv_rest.position.down_m - pv0.position.down_m
        out["de"] = pv_rest.position.east_m - pv0.position.east_m

        await offboard.stop()
        assert await until(lambda: swarm.vehicle(0).mode == "HOLD", 5)
        await sim_sleep(swarm, 0.5)
        out["hold"] = float(await tel.flight_mode() == FlightMode.HOLD)
    return out


@pytest.mark.timeout(180)
def test_mavsdk_arms_takes_off_flies_acceleration_offboard_and_stops_in_hold() -> None:
    swarm = MockSwarm(1, speedup=1.0, response="ideal").start()  # exact double integrator
    try:
        r = asyncio.run(asyncio.wait_for(fly(swarm), 150))
    finally:
        swarm.stop()
    print(r)
    # 1 m/s^2 for ~2 s: ~2 m/s, within 5 % of a*T1 for the T1 the mock actually integrated
    assert r["T1"] == pytest.approx(2.0, abs=0.1)
    assert r["v_coast"] == pytest.approx(r["v_expected"], rel=0.05)
    assert r["v_coast"] == pytest.approx(2.0, rel=0.05)
    # the position change matches the integrated acceleration (accelerate, coast, brake)
    assert r["dx"] == pytest.approx(r["dx_expected"], rel=0.05)
    assert abs(r["v_rest"]) < 0.1
    # no drift on the other axes (a residual climb rate < 2 mm/s from Hold, over ~6 s)
    assert abs(r["dz"]) < 0.03 and abs(r["de"]) < 0.01
    assert math.isfinite(r["dx"])
    assert r["hold"] == 1.0  # offboard.stop() leaves it in Hold
