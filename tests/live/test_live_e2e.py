"""End to end: the live loop flies paper_flight over real UDP loopback against mock PX4 vehicles
(a child process), judged from the mock's ground truth, never from the ground station's belief.

(a) the whole 6-vehicle mission: max |e|/rho < 1 on every vehicle and axis, |P - P_d - delta| <
    rho_inf after the settling times, no obstacle closer than its radius;
(b) per-vehicle origins: every mock vehicle's local NED frame has its own origin (its spawn
    point, its GPS_GLOBAL_ORIGIN); the ground station's mission-frame positions agree with the
    truth to < 5 cm at the start and along the flight; and a vehicle configured with
    ``local_offset`` whose GPS_GLOBAL_ORIGIN never arrives flies the same formation.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from live_harness import (
    SPEEDUP,
    Flight,
    ProbeRunner,
    assert_guarantees,
    fly,
    paper,
    paper_dict,
    position_gap,
)

from gcs_ptpf.live.command import open_links
from gcs_ptpf.live.runner import RunOptions
from gcs_ptpf.mission import parse_mission
from sitl_mock.process import MockProcess
from sitl_mock.telemetry import GPS_GLOBAL_ORIGIN

pytestmark = pytest.mark.network

#: the vehicle (1-based) configured with local_offset and denied its GPS_GLOBAL_ORIGIN
NO_GPS = 3


@pytest.fixture(scope="module")
def paper_run() -> Flight:
    return fly(paper())


def offset_mission(shift: tuple[float, float, float] = (0.0, 0.0, 0.0)):
    """paper_flight with vehicle NO_GPS's local origin given as a mission-frame offset (its spawn
    point, plus ``shift``): the ground station must not wait for its GPS_GLOBAL_ORIGIN."""
    spawn = paper().vehicles.spawn[NO_GPS - 1]
    d = paper_dict()
    d["vehicle"] = [{"number": NO_GPS, "local_offset": [float(x) for x in spawn + np.asarray(shift)]}]
    return parse_mission(d, source="paper_flight+local_offset")


#: the mock stops streaming GPS_GLOBAL_ORIGIN; only vehicles that ask (MAV_CMD_REQUEST_MESSAGE) get one
NO_ORIGIN_STREAM = {"stream_rates": {GPS_GLOBAL_ORIGIN: 0.0}}


@pytest.fixture(scope="module")
def offset_run() -> Flight:
    return fly(offset_mission(), mock=NO_ORIGIN_STREAM)


@pytest.mark.slow
def test_paper_flight_keeps_every_guarantee(paper_run: Flight) -> None:
    m = paper_run.truth
    assert m["judged_from"] == "ground truth"
    assert m["stop_reason"] == "mission complete"
    assert m["vehicles_out"] == []
    mission = paper_run.mission
    # the whole mission was flown (ticks lost to a slow machine are counted, not flown late)
    expected = round(mission.duration * mission.flight.rate) + 1
    assert m["ticks"] + m["missed_ticks"] == pytest.approx(expected, abs=2)
    assert m["ticks"] >= 0.8 * expected, f"the loop lost its rate at {SPEEDUP}x: {m['missed_ticks']} missed"
    assert m["t_end"] >= mission.duration - 2 / mission.flight.rate
    assert_guarantees(m, settled=True)
    assert all(m["verdict"].values()), m["verdict"]
    # the birds really crossed: avoidance had to act, and still nothing touched
    assert m["avoidance_intervals"], "no avoidance episode: the scenario lost its obstacles"
    # every PX4 vehicle ended in Hold (AUTO.LOITER), commanded, not by its failsafe
    for i, s in enumerate(paper_run.status):
        assert s["custom_mode"] == 0x03040000, (i, s["mode"])
        assert s["armed"], i
        assert s["failsafes"] == 0, i


@pytest.mark.slow
def test_per_vehicle_origins_are_placed_in_the_mission_frame(paper_run: Flight) -> None:
    probe = paper_run.runner.start_probe
    n = paper_run.mission.vehicles.count
    # every vehicle reports its own local frame: at rest on its spawn point it is at its origin
    for i, local in enumerate(probe["local"]):
        assert local is not None and np.linalg.norm(local) < 0.05, (i, local)
    origins = probe["origins"]
    assert all(o is not None for o in origins)
    assert len({(o.lat, o.lon) for o in origins}) == n, "the vehicles should have distinct origins"
    # ... and yet the ground station places them where they are, to < 5 cm
    err = np.linalg.norm(probe["P"] - probe["P_truth"], axis=1)
    assert np.all(err < 0.05), err
    frames = paper_run.runner.frames
    assert frames is not None
    assert np.all(np.linalg.norm(frames.offsets - paper_run.mission.vehicles.spawn, axis=1) < 0.05)
    # along the flight, belief and truth differ only by the telemetry's age (one sample at a few m/s)
    gap = position_gap(paper_run)
    assert gap.max() < 0.3, gap.max()


@pytest.mark.slow
def test_local_offset_vehicle_without_gps_origin_flies_the_same_formation(
        offset_run: Flight, paper_run: Flight) -> None:
    links = offset_run.runner.links
    assert links[NO_GPS - 1].origin is None, "the no-GPS vehicle's origin was neither asked for nor sent"
    assert all(link.origin is not None for k, link in enumerate(links) if k != NO_GPS - 1)
    probe = offset_run.runner.start_probe
    err = np.linalg.norm(probe["P"] - probe["P_truth"], axis=1)
    assert np.all(err < 0.05), err
    m = offset_run.truth
    assert m["stop_reason"] == "mission complete"
    assert_guarantees(m, settled=True)
    assert m["verdict"] == paper_run.truth["verdict"]
    # the same formation: the two flights' true tracks agree (timing jitter aside)
    a, b = offset_run.result.truth_trajectory, paper_run.result.truth_trajectory
    assert a is not None and b is not None
    common = np.intersect1d(np.round(a.t, 6), np.round(b.t, 6))
    ia = np.searchsorted(np.round(a.t, 6), common)
    ib = np.searchsorted(np.round(b.t, 6), common)
    d = np.linalg.norm(a.P[ia] - b.P[ib], axis=2)
    # two live flights differ by their ticks' timing (missed ticks, which samples made which
    # tick); a bird dodge amplifies that for a second or two: bound the bulk and the worst
    assert np.percentile(d, 95) < 0.3 and d.max() < 1.0, (np.percentile(d, 95), d.max())


def test_local_offset_is_what_places_the_vehicle() -> None:
    """A local_offset 2 m off moves the ground station's belief by exactly those 2 m: the frame
    of that vehicle comes from the configuration, not from a GPS origin."""
    shift = (2.0, -1.0, 0.0)
    mission = replace(offset_mission(shift), duration=1.0)
    with MockProcess(mission=mission, speedup=SPEEDUP, telemetry_rate=mission.flight.rate,
                     **NO_ORIGIN_STREAM) as mp:
        eps = {s.number: f"udpin:127.0.0.1:{mp.send_port(i)}" for i, s in enumerate(mission.vehicles.specs)}
        links = open_links(mission, None, eps)
        try:
            runner = ProbeRunner(mission, links, RunOptions(speedup=SPEEDUP, clock="vehicle",
                                                            install_signal_handlers=False))
            runner.connect()
            runner.localise()
            P, _Q, _age = runner.states()
            truth = mp.truth().positions
            runner.finish_hooks()
        finally:
            for link in links:
                link.close()
    d = P - truth
    assert np.allclose(d[NO_GPS - 1], shift, atol=0.05), d[NO_GPS - 1]
    others = np.delete(d, NO_GPS - 1, axis=0)
    assert np.all(np.linalg.norm(others, axis=1) < 0.05)
