"""A seeded, deterministic mock flight whose trajectory is recorded once and compared since.

Six vehicles (PX4, ArduCopter and ideal responses, one with a lag, gust disturbance) driven over
real loopback sockets in simulated time (``MockSwarm.advance``): arming, OFFBOARD/GUIDED,
takeoff, acceleration, velocity and position setpoints, a land. The recorded positions,
velocities and accelerations (``data/golden_trajectory.npz``, made by running this module with
the mock as it was before its physics and I/O were restructured) pin the mock's dynamics: any
change of the numbers, however it comes about, fails ``test_mock_golden.py``.

    GCS_PTPF_JIT=0 .venv/bin/python tests/mock/golden_case.py --record   # only on purpose
"""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "data" / "golden_trajectory.npz"
SAMPLE_DT = 0.05  # s of simulated time between recorded samples
DURATION = 6.0  # s


def run_case() -> dict[str, np.ndarray]:
    """Fly the seeded case; (samples, 6, 3) positions, velocities, accelerations and times."""
    sys.path.insert(0, str(HERE.parents[1]))
    from gcs_ptpf.plant import PlantParams
    from sitl_mock import MockSwarm, wire

    spawn = [[0, 0, 0], [3, 0, 0], [6, 0, 0], [9, 0, 4.0], [12, 0, 0], [15, 0, 6.0]]
    swarm = MockSwarm(
        spawn=spawn,
        autopilot=["px4", "px4", "ardupilot", "ardupilot", "px4", "px4"],
        response=[None, None, None, None, "ideal", "ideal"],
        plant=PlantParams(a_max=6.0, lag=0.15),
        disturbance="gusts", disturbance_params={"amplitude": 0.4}, seed=7,
    )
    n = swarm.count
    fr = wire.Framer(255, 190)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))

    def send(i: int, buf: bytes) -> None:
        sock.sendto(buf, ("127.0.0.1", swarm.listen_port(i)))

    def cmd(i: int, command: int, *p: float) -> None:
        params = [*p] + [0.0] * (7 - len(p))
        send(i, fr.encode(fr.mav.command_long_encode(swarm.sysids[i], 1, command, 0, *params)))

    def sp(i: int, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)):
        send(i, fr.frame(wire.SET_POSITION_TARGET_LOCAL_NED, 0, *pos, *vel, *acc, 0.0, 0.0,
                         mask, swarm.sysids[i], 1, 1))

    def setpoints(t: float) -> None:
        a = (0.8 * np.sin(1.3 * t), 0.6 * np.cos(0.7 * t), -0.3 * np.sin(2.1 * t))
        sp(0, 3135, acc=tuple(float(x) for x in a))
        sp(1, 0x0DC7, vel=(1.0, -0.5, -0.4 if t < 3 else 0.2))
        sp(2, 0x0DF8, pos=(2.0, 1.0, -3.0))
        sp(3, 3135, acc=(0.5, 0.0, 0.0) if t < 4 else (-0.5, 0.2, 0.1))
        sp(4, 3135, acc=(0.0, 0.0, -1.0) if t < 2 else (1.0, 1.0, 0.0))
        sp(5, 0x0DC0, pos=(3.0, -2.0, -5.0), vel=(0.5, 0.0, 0.0))

    out: dict[str, list] = {"t": [], "P": [], "Q": [], "A": []}
    try:
        for i in range(n):
            sp(i, 3135)
        swarm.advance(0.2)
        for i in range(n):
            cmd(i, 400, 1)  # arm
        swarm.advance(0.05)
        for i in (0, 1, 4, 5):
            cmd(i, 176, 1, 6)  # PX4 OFFBOARD
        for i in (2, 3):
            cmd(i, 176, 1, 4)  # ArduCopter GUIDED
        cmd(2, 22, 0, 0, 0, 0, 0, 0, 2.0)  # ArduCopter takeoff to 2 m
        k = 0
        steps = round(DURATION / SAMPLE_DT)
        while k < steps:
            t = swarm.sim_time
            if k == 80:
                cmd(1, 21)  # PX4 vehicle 1 lands
            setpoints(t)
            swarm.advance(SAMPLE_DT)
            tr = swarm.truth()
            out["t"].append(tr.t)
            out["P"].append(tr.positions)
            out["Q"].append(tr.velocities)
            out["A"].append(tr.accelerations)
            k += 1
    finally:
        swarm.stop()
        sock.close()
    return {k: np.asarray(v) for k, v in out.items()}


if __name__ == "__main__":
    res = run_case()
    if "--record" in sys.argv:
        GOLDEN.parent.mkdir(exist_ok=True)
        np.savez_compressed(GOLDEN, **res)
        print(f"recorded {GOLDEN} ({res['P'].shape})")
    else:
        ref = np.load(GOLDEN)
        for k in res:
            print(k, float(np.max(np.abs(res[k] - ref[k]))))
