"""``gcs-ptpf agent MISSION --vehicle I``: fly one vehicle of a distributed swarm.

Its own MAVLink link, handshake, supervision and tlog (the central loop's), its law exchanging
messages with the other agents over zenoh (peer mode on loopback unless ``--zenoh`` gives a
configuration file: docs/distributed.md for a zenohd router or several machines).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from gcs_ptpf.cli_types import positive_float
from gcs_ptpf.errors import StartupError
from gcs_ptpf.live.runner import LiveRunner, RunOptions, RunResult, atomic_write_text
from gcs_ptpf.mission import Mission, load_mission

#: zenoh TCP port of vehicle N when neither --zenoh nor --zenoh-listen is given: BASE + N
ZENOH_BASE_PORT = 7450


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission TOML file")
    parser.add_argument("--vehicle", type=int, required=True, metavar="N",
                        help="the vehicle this agent flies (its number in the mission, from 1)")
    parser.add_argument("--endpoint", metavar="CONN",
                        help="its pymavlink connection string (default: the mission's)")
    parser.add_argument("--zenoh", metavar="CONFIG", help="zenoh configuration file (JSON5)")
    parser.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                        help=f"zenoh endpoint to listen on (default tcp/127.0.0.1:{ZENOH_BASE_PORT}+N)")
    parser.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint to connect to (repeatable; default: the other vehicles' "
                             "default ports on 127.0.0.1)")
    parser.add_argument("--start-at", type=float, metavar="CLOCK",
                        help="mission time 0 at this clock value (default: agreed by the agents)")
    parser.add_argument("--out", type=Path, help="output folder (default out/agent-<mission>-<N>)")
    parser.add_argument("--speedup", type=positive_float, default=1.0,
                        help="the vehicles' clock runs this much faster than real time (SITL)")
    parser.add_argument("--clock", choices=("wall", "vehicle"), default=None,
                        help="mission clock: Unix time (wall) or the vehicles' (default: vehicle "
                             "when --speedup != 1)")
    parser.add_argument("--duration", type=positive_float, help="fly at most this long [mission s]")
    parser.add_argument("--status", choices=("auto", "rich", "line", "json", "none"), default="auto")
    parser.add_argument("--no-figures", action="store_true")
    for name, what in (("wait", "mission s a tick waits for a neighbour's message"),
                       ("drop", "fraction of outgoing messages dropped"),
                       ("latency", "wall s added to every outgoing message"),
                       ("jitter", "up to this many wall s more, uniformly (reorders)")):
        parser.add_argument(f"--{name}", type=float, metavar="X",
                            help=f"test: {what} (overrides distributed.{name})")
    parser.add_argument("--seed", type=int, help="test: the loss RNG's seed (distributed.seed)")


def vehicle_index(mission: Mission, number: int) -> int:
    numbers = [s.number for s in mission.vehicles.specs]
    if number not in numbers:
        raise StartupError(f"--vehicle {number}: the mission {mission.name} has vehicles "
                           f"{numbers[0]}..{numbers[-1]}")
    return numbers.index(number)


def with_overrides(mission: Mission, args: argparse.Namespace) -> Mission:
    spec = mission.distributed
    changes = {k: getattr(args, k) for k in ("wait", "drop", "latency", "jitter", "seed")
               if getattr(args, k, None) is not None}
    if "drop" in changes and not 0 <= changes["drop"] <= 1:
        raise StartupError(f"--drop {changes['drop']}: must be a fraction in [0, 1]")
    for k in ("wait", "latency", "jitter"):
        if k in changes and not changes[k] >= 0:
            raise StartupError(f"--{k} {changes[k]}: must be >= 0 s")
    if args.duration is not None:
        mission = replace(mission, duration=args.duration)
    return replace(mission, distributed=replace(spec, **changes)) if changes else mission


def open_bus(mission: Mission, number: int, args: argparse.Namespace) -> Any:
    """The zenoh bus (wrapped in the loss injection if the mission or flags ask for it)."""
    from gcs_ptpf.agent.transport import LossyBus, ZenohBus, zenoh_config

    listen = args.zenoh_listen or ([] if args.zenoh else [f"tcp/127.0.0.1:{ZENOH_BASE_PORT + number}"])
    connect = args.zenoh_connect or ([] if args.zenoh else [
        f"tcp/127.0.0.1:{ZENOH_BASE_PORT + s.number}" for s in mission.vehicles.specs
        if s.number != number])
    try:
        conf = zenoh_config(args.zenoh, listen, connect)
        bus: Any = ZenohBus(conf)
    except ValueError as exc:
        raise StartupError(str(exc)) from exc
    except Exception as exc:  # zenoh's own errors (a port in use, a bad endpoint)
        raise StartupError(f"zenoh session failed to open: {exc}") from exc
    d = mission.distributed
    if d.drop > 0 or d.latency > 0 or d.jitter > 0:
        bus = LossyBus(bus, d.drop, d.latency, d.jitter, seed=d.seed + number)
    return bus


def status_printer(mode: str, number: int) -> Any:
    if mode != "json":
        from gcs_ptpf.live.status import StatusView

        return StatusView(mode)

    class Json:
        def __enter__(self) -> Json:
            return self

        def __exit__(self, *exc: object) -> None:
            return None

        def update(self, runner: LiveRunner, out: Any, t: float) -> None:
            from gcs_ptpf.agent.stepper import DistributedLaw

            st = runner.law if isinstance(runner.law, DistributedLaw) else None  # an agent's is
            xi = 0.0
            if out is not None:
                xi = float(abs((runner.states()[0] - out.q1 - runner.mission.law.delta) / out.rho1).max())
            c = st.counters if st is not None else None
            print(json.dumps({"vehicle": number, "t": round(t, 2), "xi1": round(xi, 3),
                              "active": bool(runner._active[0]),
                              "lost": sorted(j + 1 for j in st.lost) if st else [],
                              "in": [j + 1 for j in st.agent.in_neighbours] if st else [],
                              "exact": c.exact_ticks if c else 0, "ticks": c.ticks if c else 0,
                              "extrapolated": c.extrapolated if c else 0}), flush=True)

    return Json()


def run(args: argparse.Namespace) -> int:
    from gcs_ptpf.agent.runner import AgentRunner
    from gcs_ptpf.live.command import enable_progress, recording, write_outputs
    from gcs_ptpf.mavlink.endpoints import check_endpoint
    from gcs_ptpf.mavlink.link import VehicleLink
    from gcs_ptpf.mavlink.signing import mission_signing_key

    enable_progress()
    mission = with_overrides(load_mission(args.mission), args)
    index = vehicle_index(mission, args.vehicle)
    spec = mission.vehicles.specs[index]
    try:
        ep = mission.flight.endpoint_for(index, args.endpoint or spec.endpoint)
        where = "--endpoint" if args.endpoint else f"{mission.source}: vehicle {spec.number} endpoint"
        check_endpoint(ep, where)
    except ValueError as exc:
        raise StartupError(str(exc)) from exc
    out = args.out or Path("out") / f"agent-{mission.name}-{spec.number}"
    clock = args.clock or ("vehicle" if args.speedup != 1.0 else "wall")
    bus = open_bus(mission, spec.number, args)
    tlog = out / "run.tlog"
    runner: AgentRunner | None = None
    try:
        with recording(tlog) as writer:
            key = mission_signing_key(mission.flight.signing_key, mission.source)
            ap = spec.autopilot if spec.autopilot != "auto" else None
            try:
                link = VehicleLink(index, ep, spec.sysid, mission.flight.gcs_system_id, ap,
                                   writer.write, signing_key=key)
            except (ConnectionError, ValueError) as exc:
                raise StartupError(str(exc)) from exc
            opts = RunOptions(speedup=args.speedup, clock=clock, duration=args.duration,
                              tlog_path=tlog)
            runner = AgentRunner(mission, index, link, bus, opts, writer, args.start_at,
                                 record=out / "record.bin")
            view = status_printer(args.status, spec.number)
            runner.status_cb = view.update
            try:
                with view:
                    result = runner.run()
            finally:
                link.close()
                runner.close()
                write_agent_report(out / "agent.json", runner, None)
        paths = write_outputs(out, result, runner, not args.no_figures)
        write_agent_report(out / "agent.json", runner, result)
    finally:
        bus.close()
    m = result.metrics
    print(f"vehicle {spec.number}: {m['ticks']} ticks ({m['missed_ticks']} missed), stop: "
          f"{m['stop_reason']}; violations {m['violations']}; filter ticks exact "
          f"{runner.stepper.counters.exact_ticks} of {runner.stepper.counters.ticks}; wrote "
          + ", ".join(sorted({str(p) for p in paths.values()})), file=sys.stderr)
    return int(m.get("exit_code", 0))


def _flight_wall(events: list[dict[str, Any]]) -> float | None:
    t = {e["kind"]: e["t_wall"] for e in events if e["kind"] in ("mission_start", "stopped")}
    return t["stopped"] - t["mission_start"] if len(t) == 2 else None


def write_agent_report(path: Path, runner: Any, result: RunResult | None) -> None:
    """What the swarm merges besides the record: events, link statistics, the start."""
    report = {"vehicle": runner.number, "start_clock": runner.start_clock,
              "stop_reason": runner.stop_reason, "events": runner.events,
              "distributed": runner.stepper.report(), "time": time.time(),
              # this process's CPU so far, and the wall s from the mission's start to its stop
              "cpu_s": time.process_time(), "flight_wall_s": _flight_wall(runner.events),
              # CPU s and wall s of the flight loop alone (from the agreed start to the end)
              "flight_cpu": runner.flight_cpu}
    if result is not None:
        report["metrics"] = {k: result.metrics.get(k) for k in (
            "ticks", "missed_ticks", "stop_reason", "exit_code", "vehicles_out", "links",
            "tick_ms", "core_ms", "latency_ms")}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(report, indent=1, default=str) + "\n")
