"""Harness for the live-loop tests: the real :class:`LiveRunner` over loopback sockets against a
mock swarm in a child process (:class:`sitl_mock.process.MockProcess`), judged from the mock's
ground truth.

Everything is sized for a shared, noisy 2-core machine: the mock runs at ``SPEEDUP`` (2x keeps
the 50 Hz loop on its rate), mission time is the vehicles' simulated clock (``clock="vehicle"``),
and assertions are about mission time and behaviour, never wall-clock durations. Actions during
a flight (silence a vehicle, inject packets, stop the run) are *hooks* keyed on mission time:
the control loop notices the tick and hands the action to a worker thread, so a slow action
(a pipe round trip to the mock) never stalls a tick.
"""

from __future__ import annotations

import queue
import threading
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.live.command import open_links, recording
from gcs_ptpf.live.runner import PHASE_STEP, LiveRunner, RunOptions, RunResult
from gcs_ptpf.mission import Mission, load_mission
from sitl_mock.process import MockProcess

ROOT = Path(__file__).resolve().parents[2]
PAPER_FLIGHT = ROOT / "mission_configs" / "paper_flight.toml"
SPEEDUP = 2.0

#: PX4 heartbeat custom_mode: main << 16 | sub << 24
PX4_HOLD = (4 << 16) | (3 << 24)  # AUTO.LOITER = 0x03040000
PX4_OFFBOARD = 6 << 16
#: ArduCopter mode numbers
AP_GUIDED, AP_LOITER, AP_BRAKE = 4, 5, 17

#: Mock parameters under which PX4's offboard-loss failsafe lands at once instead of holding:
#: a vehicle found in Hold after a stop was put there by the ground station, not by a failsafe.
FAILSAFE_LANDS = {"COM_OBL_RC_ACT": 4.0, "COM_FAIL_ACT_T": 0.0}


def paper_dict() -> dict[str, Any]:
    """paper_flight.toml as a dict, to build variants with :func:`parse_mission`."""
    return tomllib.loads(PAPER_FLIGHT.read_text(encoding="utf-8"))


def paper(duration: float | None = None, **flight: Any) -> Mission:
    """paper_flight, optionally shortened and with flight settings changed."""
    m = load_mission(PAPER_FLIGHT)
    if duration is not None:
        m = replace(m, duration=duration)
    if flight:
        m = replace(m, flight=replace(m.flight, **flight))
    return m


class ProbeRunner(LiveRunner):
    """A LiveRunner with hooks on mission time and a snapshot of the start."""

    def __init__(self, *args: Any, hooks: Sequence[tuple[float, Callable[[ProbeRunner], Any]]] = (),
                 truth_now: Callable[[], tuple[float, NDArray, NDArray]] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.hooks = sorted(hooks, key=lambda h: h[0])
        self.fired: list[tuple[float, float]] = []  # (hook time, tick time it fired at)
        self.hook_results: list[Any] = []
        self.hook_errors: list[BaseException] = []
        self.start_probe: dict[str, Any] = {}
        self.grid: list[float] = []  # per tick: the vehicles' clock at its mission time 0
        self._truth_now = truth_now
        self._jobs: queue.Queue[Callable[[], None] | None] = queue.Queue()
        self._worker = threading.Thread(target=self._work, name="live-test-hooks", daemon=True)
        self._worker.start()

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                self.hook_results.append(job())
            except BaseException as exc:  # reported by the test
                self.hook_errors.append(exc)

    def finish_hooks(self, timeout: float = 30.0) -> None:
        self._jobs.put(None)
        self._worker.join(timeout)

    def warm_up(self) -> None:
        # After localise and the |e(0)| check, before take-off: what the ground station believes
        # (telemetry + its frames) next to the mock's ground truth, vehicles at rest.
        P, Q, _age = self.states()
        self.start_probe = {"P": P.copy(), "Q": Q.copy(),
                            "local": [link.local.position if link.local else None for link in self.links],
                            "origins": [link.origin for link in self.links]}
        if self._truth_now is not None:
            _t, Pt, Qt = self._truth_now()
            self.start_probe.update(P_truth=np.array(Pt), Q_truth=np.array(Qt))
        super().warm_up()

    def _dispatch(self, law: Any, t: float, *args: Any, **kwargs: Any) -> Any:
        res = super()._dispatch(law, t, *args, **kwargs)  # every vehicle answered for tick t
        self.grid.append(self.mission_start_clock + getattr(self, "_phase", 0.0))
        self._fire(t)
        return res

    def _fire(self, t: float) -> None:
        while self.hooks and self.hooks[0][0] <= t + 1e-9:
            when, fn = self.hooks.pop(0)
            self.fired.append((when, t))
            self._jobs.put(lambda fn=fn: fn(self))

    @property
    def mission_start_clock(self) -> float:
        """The vehicles' clock [s] when the mission started."""
        return next(float(e["clock"]) for e in self.events if e["kind"] == "mission_start")

    def mission_time(self, sim_t: float) -> float:
        """Mission time of the mock's simulated time ``sim_t``: the loop locks its tick grid to
        the telemetry's phase, so tick k flies at (start clock + grid shift + k h)."""
        return sim_t - (self.grid[-1] if self.grid else self.mission_start_clock)


def loss_window(silenced: tuple[float, float], timeout: float, h: float) -> tuple[float, float]:
    """Mission-time window in which a vehicle silenced between mission times ``silenced`` must be
    reported lost: its last sample is ``timeout`` old (vehicle clock) at the first tick after.

    Mission time follows the telemetry's phase (``_lock_phase``): it runs at most PHASE_STEP
    faster or slower than the vehicles' clock, so a timeout of vehicle time spans up to
    ``timeout * (1 +- PHASE_STEP)`` of mission time; one tick for the grid."""
    before, after = silenced
    return (before + timeout * (1.0 - PHASE_STEP) - 2.0 * h,
            after + timeout * (1.0 + PHASE_STEP) + h + 1e-6)


@dataclass
class Flight:
    """What a test looks at after a flight."""

    mission: Mission
    runner: ProbeRunner
    result: RunResult | None
    error: BaseException | None
    status: list[dict[str, Any]]  # the mock's view of every vehicle right after the run
    ports: list[tuple[int | None, int | None, int | None]]
    tlog: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def truth(self) -> dict[str, Any]:
        assert self.result is not None and self.result.metrics_truth is not None, self.error
        return self.result.metrics_truth

    def vehicle_metrics(self, number: int) -> dict[str, Any]:
        return next(v for v in self.truth["vehicles"] if v["vehicle"] == number)


def endpoint(mock: MockProcess, i: int, transport: str) -> str:
    if transport == "tcp":
        return f"tcp:127.0.0.1:{mock.tcp_port(i)}"
    return f"udpin:127.0.0.1:{mock.send_port(i)}"


def fly(mission: Mission, *, speedup: float = SPEEDUP, transport: str | Sequence[str] = "udp",
        mock: dict[str, Any] | None = None, options: dict[str, Any] | None = None,
        hooks: Sequence[tuple[float, Callable[[ProbeRunner], Any]]] = (),
        tlog: Path | None = None, before: Callable[[MockProcess], None] | None = None,
        endpoints: dict[int, str] | None = None, expect_error: bool = False,
        linger: float = 0.0) -> Flight:
    """Fly ``mission`` against a fresh MockProcess (free ports) and collect the results.

    ``transport``: "udp" (PX4 SITL style, udpin on the vehicle's send port) or "tcp" (ArduPilot
    SITL style), one value or one per vehicle. ``mock``: MockProcess/MockSwarm options.
    ``options``: RunOptions fields. Hooks get the runner; ``runner.mock`` is the MockProcess.
    ``linger``: simulated seconds to let the mock run on after the run before reading its status
    (so a vehicle that would fall into a failsafe once the ground station is gone does so).
    """
    n = mission.vehicles.count
    transports = [transport] * n if isinstance(transport, str) else list(transport)
    # The ground station's law is designed for the paper's double integrator: the mock's
    # ``ideal`` response unless a test asks for another (``mock={"response": "px4"}``).
    kw: dict[str, Any] = {"speedup": speedup, "telemetry_rate": mission.flight.rate,
                          "response": "ideal"}
    if any(t == "tcp" for t in transports):
        kw["transport"] = "both" if any(t == "udp" for t in transports) else "tcp"
    kw.update(mock or {})
    # ArduCopter's default GUID_TIMEOUT (3 s) exceeds flight.max_stall (1 s): the ground station
    # refuses it; the mock's ArduCopters are set as a user would set theirs
    kw["params"] = {"GUID_TIMEOUT": 1.0, **(kw.get("params") or {})}
    with MockProcess(mission=mission, **kw) as mp:
        if before is not None:
            before(mp)

        truth_times: list[float] = []  # the mock's clock at each tick's truth sample

        def snapshot() -> tuple[float, NDArray, NDArray]:
            tr = mp.truth()
            return tr.t, tr.positions, tr.velocities

        def truth() -> tuple[float, NDArray, NDArray]:
            sample = snapshot()
            truth_times.append(sample[0])
            return sample

        eps = {spec.number: endpoint(mp, i, transports[i]) for i, spec in enumerate(mission.vehicles.specs)}
        eps.update(endpoints or {})
        opts = {"speedup": speedup, "clock": "vehicle", "truth": truth, "status": "none",
                "install_signal_handlers": False, "startup_timeout": 60.0, "stop_timeout": 10.0,
                "tlog_path": tlog}
        opts.update(options or {})
        result: RunResult | None = None
        error: BaseException | None = None
        rec_ctx = recording(tlog) if tlog is not None else _NoRecording()
        with rec_ctx as writer:
            links = open_links(mission, writer.write if writer is not None else None, eps)
            runner = ProbeRunner(mission, links, RunOptions(**opts), writer, hooks=hooks, truth_now=snapshot)
            runner.mock = mp  # type: ignore[attr-defined]
            try:
                result = runner.run()
            except Exception as exc:
                if not expect_error:
                    raise
                error = exc
            finally:
                runner.finish_hooks()
                for link in links:
                    link.close()
        if linger > 0:
            _wait_sim(mp, mp.truth().t + linger)
        after = mp.truth()  # the ground truth once the run (and the linger) is over
        status = [mp.vehicle_status(i) for i in range(n)]
        ports = list(mp.ports)
    if runner.hook_errors:
        raise runner.hook_errors[0]
    return Flight(mission, runner, result, error, status, ports, tlog,
                  {"truth_times": np.array(truth_times), "truth_after": after})


def _wait_sim(mp: MockProcess, t_sim: float, wall_limit: float = 60.0) -> None:
    """Wait until the mock's simulated clock reaches ``t_sim`` (a guard, not a timing claim)."""
    deadline = time.monotonic() + wall_limit
    while mp.truth().t < t_sim:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the mock's clock did not reach {t_sim:.2f} s")
        time.sleep(0.01)


class _NoRecording:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def assert_guarantees(metrics: dict[str, Any], numbers: Sequence[int] | None = None,
                      settled: bool = True) -> None:
    """Envelopes held (max |e|/rho < 1 per vehicle and axis), no collision and, if ``settled``,
    |P - P_d - delta| < rho_inf after the settling times, for the vehicles ``numbers`` (all)."""
    for v in metrics["vehicles"]:
        if numbers is not None and v["vehicle"] not in numbers:
            continue
        who = f"vehicle {v['vehicle']}"
        assert v["violations"] == 0, (who, v)
        for ax in "xyz":
            assert v["max_xi1"][ax] < 1.0, (who, ax, v["max_xi1"])
            assert v["max_xi2"][ax] < 1.0, (who, ax, v["max_xi2"])
            if settled:
                assert v["final_error"][ax] < v["rho_inf"][ax], (who, ax, v["final_error"])
        for o in v["obstacles"]:
            assert o["collision_samples"] == 0, (who, o)
            assert o["min_distance"] > o["radius"], (who, o)
    if numbers is None:
        assert metrics["violations"] == 0
        assert metrics["collisions"] == 0


def position_gap(flight: Flight, max_skew: float = 0.05) -> NDArray[np.float64]:
    """|P believed from telemetry - P true| (m) per vehicle, at every tick whose truth sample was
    taken within ``max_skew`` mission seconds of the tick (a process descheduled between the
    tick and its truth sample compares a position with a later one: that is not a frame error)."""
    assert flight.result is not None
    a, b = flight.result.trajectory, flight.result.truth_trajectory
    assert a is not None and b is not None
    skew = flight.extra["truth_times"] - np.asarray(flight.runner.grid) - a.t
    keep = np.abs(skew) <= max_skew
    assert keep.mean() > 0.9, f"only {keep.mean():.0%} of the truth samples were on time"
    return np.linalg.norm(a.P[keep] - b.P[keep], axis=2)
