"""``gcs-ptpf identify``: recover a known response from a synthetic log, fit the real SITL step
logs, refuse logs that cannot be identified."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf.cli import main
from gcs_ptpf.identify import identify_response
from gcs_ptpf.tlog import TlogWriter

DATA = Path(__file__).parent / "data"
PX4_LOG = DATA / "px4_sih_accel_steps.tlog"
ARDU_LOG = DATA / "arducopter_default_accel_steps.tlog"
W0_US = 1_797_000_000_000_000
MASK_ACCEL = 3135


def _mavlink(sysid: int, compid: int):
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def synthetic_flight(
    path: Path,
    *,
    dead: float = 0.1,
    lag: float = 0.07,
    drag: float = 1.0,
    jerk: float | None = None,
    steps: bool = True,
    clock_rate: float = 1.004,
    send_positions: bool = True,
    seed: int = 1,
) -> Path:
    """A vehicle (system 1) flown by a GCS (255) with acceleration setpoints at 50 Hz: steps of
    +-2 and +-4 m/s^2 for 0.8 s on N, E, D, a weak position hold in between (or, ``steps=False``,
    a hover). The truth runs at 1 kHz on the vehicle clock, which runs ``clock_rate`` times
    slower than the log's clock; telemetry at 50 Hz arrives 0-4 ms late (bursts of 30 ms)."""
    rng = np.random.default_rng(seed)
    dt = 0.001
    values = (2.0, -2.0, 4.0, -4.0)
    schedule = [
        (axis, 3.0 + 4.0 * (len(values) * axis + k), v) for axis in range(3) for k, v in enumerate(values)
    ]
    T = 3.0 + 4.0 * len(schedule) + 2.0 if steps else 20.0
    veh, gcs = _mavlink(1, 1), _mavlink(255, 190)
    p = np.array([0.0, 0.0, -5.0])
    p0 = p.copy()
    v = np.zeros(3)
    a = np.zeros(3)
    y = np.zeros(3)  # jerk-limited demand
    applied = 0  # index of the setpoint acting on the vehicle
    decay, lag_step = np.exp(-drag * dt), 1.0 - np.exp(-dt / lag)
    sent: list[tuple[float, np.ndarray]] = []  # (vehicle time it applies, command)
    records: list[tuple[int, bytes]] = []
    n = round(T / dt)
    next_sp = 0.0  # next GCS send time, log clock, s since W0
    k_sp = 0
    for i in range(n + 1):
        b = i * dt  # vehicle time
        w = b * clock_rate  # log clock
        if w >= next_sp:
            if steps:
                cmd = -1.0 * (p - p0) - 2.0 * v
                for axis, t_on, val in schedule:
                    if t_on <= w < t_on + 0.8:
                        cmd[axis] = val
            else:
                cmd = rng.normal(0.0, 0.05, 3)
            sent.append((b, cmd.copy()))
            msg = gcs.set_position_target_local_ned_encode(
                k_sp * 20, 1, 1, 1, MASK_ACCEL, 0, 0, 0, 0, 0, 0, *cmd.tolist(), 0, 0
            )
            records.append((W0_US + round(w * 1e6), msg.pack(gcs)))
            k_sp += 1
            next_sp += 0.02
        if i % 20 == 0 and send_positions:
            vm = v + rng.normal(0.0, 0.005, 3)
            delay = 0.030 if rng.random() < 0.03 else rng.uniform(0.0, 0.004)
            msg = veh.local_position_ned_encode(5000 + round(b * 1000), *p.tolist(), *vm.tolist())
            records.append((W0_US + round((w + delay) * 1e6), msg.pack(veh)))
        if i % 1000 == 0:
            hb = veh.heartbeat_encode(2, 12, 0x81 | 0x1C, 6 << 16, 4)
            records.append((W0_US + round(w * 1e6) + 1, hb.pack(veh)))
        # Truth: the command that applies dead s ago (vehicle time), lag, drag.
        while applied + 1 < len(sent) and sent[applied + 1][0] <= b - dead:
            applied += 1
        u = sent[applied][1] if sent[applied][0] <= b - dead else np.zeros(3)
        if jerk is not None:
            y += np.clip(u - y, -jerk * dt, jerk * dt)
            u = y
        a += (u - a) * lag_step
        v_new = v * decay + a * (1.0 - decay) / drag
        p += 0.5 * (v + v_new) * dt
        v = v_new
    records.sort(key=lambda r: r[0])
    with TlogWriter(path) as writer:
        for stamp, packet in records:
            writer.write(packet, stamp)
    return path


@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthetic_flight(tmp_path_factory.mktemp("identify") / "synthetic.tlog")


def test_synthetic_parameters_recovered_via_cli(synthetic_log: Path, tmp_path: Path, capsys) -> None:
    out_json, out_png = tmp_path / "fit.json", tmp_path / "fit.png"
    rc = main(["identify", str(synthetic_log), "--json", str(out_json), "--figure", str(out_png)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "[vehicles.response]" in printed and "dead_time_s = [" in printed
    assert "jerk_max =" not in printed and "tilt_max_deg" not in printed
    doc = json.loads(out_json.read_text())
    fit = doc["vehicles"]["1"]
    for axis in ("x", "y", "z"):
        a = fit["axes"][axis]
        assert a["dead_time_s"] == pytest.approx(0.1, rel=0.1), (axis, a)
        assert a["lag_s"] == pytest.approx(0.07, rel=0.1), (axis, a)
        assert a["drag_per_s"] == pytest.approx(1.0, rel=0.1), (axis, a)
        assert a["jerk_max"] is None and a["a_max"] is None, (axis, a)
        assert a["r2"] > 0.99 and a["samples"] > 400, (axis, a)
        assert "detected" in a["note"]  # no schedule beside the log
    assert fit["response"]["dead_time_s"] == pytest.approx(
        [fit["axes"][k]["dead_time_s"] for k in "xyz"], abs=6e-4)
    assert out_png.stat().st_size > 10_000


@pytest.fixture(scope="module")
def px4_fit():
    return identify_response(PX4_LOG)[1]


@pytest.fixture(scope="module")
def ardu_fit():
    return identify_response(ARDU_LOG, sysid=1)[1]


def test_px4_sih_step_log(px4_fit) -> None:
    """PX4 SIH: horizontal dead ~110-125 ms, lag 30-55 ms with SIH's ~1 /s drag fitted (the
    fit without drag is far worse), no jerk limit; vertical dead ~0, lag ~65 ms, drag ~0.9."""
    f = px4_fit
    assert f.clock == "boot"
    for i in (0, 1):  # x = East, y = North
        assert 0.095 <= f.dead_time_s[i] <= 0.135
        assert 0.02 <= f.lag_s[i] <= 0.07
        assert 0.85 <= f.drag_per_s[i] <= 1.2
        assert f.jerk_max[i] is None
        assert f.r2[i] > 0.985
        assert f.axes[i].tried["base"] > 5 * f.axes[i].tried["drag_per_s"]
    assert f.dead_time_s[2] <= 0.03
    assert 0.04 <= f.lag_s[2] <= 0.09
    assert 0.7 <= f.drag_per_s[2] <= 1.1
    assert f.r2[2] > 0.96
    assert all(a.validation_r2 > 0.85 for a in f.axes)  # the chirp, not used in the fit
    assert f.jerk_max_xy is None and f.tilt_max_deg is None
    assert (f.samples > 600).all()


def test_arducopter_default_step_log(ardu_fit) -> None:
    """ArduCopter defaults: horizontal jerk limit ~5.3 m/s^3 (PSC_JERK_XY = 5) then ~80 ms of
    delay; no tilt limit reached (the jerk limit keeps |a| < ~4 m/s^2); vertical poorly fitted."""
    f = ardu_fit
    for i in (0, 1):
        assert 4.8 <= f.jerk_max[i] <= 6.0
        assert 0.06 <= f.dead_time_s[i] + f.lag_s[i] <= 0.10
        assert f.drag_per_s[i] <= 0.2
        assert np.isnan(f.a_max[i])
        assert f.r2[i] > 0.99
        assert 3.0 <= f.axes[i].a_peak <= 5.0
    assert f.jerk_max_xy == pytest.approx(5.35, abs=0.5)
    assert f.tilt_max_deg is None
    assert f.axes[2].fitted and 0.8 < f.r2[2] < 0.95
    r = f.response()
    assert set(r) == {"dead_time_s", "lag_s", "drag_per_s", "jerk_max"}


def _refused(argv: list[str], capsys) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    return lines[0]


def test_hover_log_refused(tmp_path: Path, capsys) -> None:
    log = synthetic_flight(tmp_path / "hover.tlog", steps=False)
    msg = _refused(["identify", str(log)], capsys)
    assert "too little excitation" in msg and "commanded acceleration std" in msg


def test_log_without_setpoints_refused(capsys) -> None:
    msg = _refused(["identify", str(DATA / "real_arducopter_flight.tlog")], capsys)
    assert "no SET_POSITION_TARGET_LOCAL_NED" in msg


def test_log_without_local_position_refused(tmp_path: Path, capsys) -> None:
    log = synthetic_flight(tmp_path / "nolp.tlog", steps=False, send_positions=False)
    msg = _refused(["identify", str(log), "--vehicle", "1"], capsys)
    assert "LOCAL_POSITION_NED" in msg
