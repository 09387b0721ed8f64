"""``gcs-ptpf demo``: fly the flyable paper mission against bundled mock vehicles.

Starts a :class:`sitl_mock.MockSwarm` for ``mission_configs/paper_flight.toml`` in this process
(its own thread, real UDP sockets on loopback, sped up), flies the mission through
:class:`~gcs_ptpf.live.runner.LiveRunner` exactly as against real vehicles, and writes
``metrics.json`` (judged from the mock's ground truth), ``metrics_telemetry.json`` (judged from
what the ground station received), the figures, the trajectory and the two-way ``run.tlog``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from gcs_ptpf.cli_types import positive_float
from gcs_ptpf.live.command import enable_progress, fly, open_links, preflight, recording, write_outputs
from gcs_ptpf.live.runner import RunOptions, RunResult
from gcs_ptpf.mission import Mission, load_mission
from gcs_ptpf.response import profile
from gcs_ptpf.shipped import missions_dir
from gcs_ptpf.vehicle_options import add_vehicle_arguments, apply_vehicle_arguments, with_response

#: the shipped missions (mission_configs/ in a checkout, gcs_ptpf/missions in a wheel)
MISSIONS = missions_dir()
DEFAULT_SPEEDUP = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mission", type=Path, default=MISSIONS / "paper_flight.toml",
                        help="mission file or shipped mission name (default paper_flight)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument("--speedup", type=positive_float, default=DEFAULT_SPEEDUP,
                        help=f"simulated time per wall second (default {DEFAULT_SPEEDUP:g})")
    parser.add_argument("--realtime", action="store_true", help="fly at 1x")
    parser.add_argument("--duration", type=positive_float, help="fly at most this long [mission s]")
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None,
                        help="mock autopilot for every vehicle (default: the mission's, PX4)")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--status", choices=("auto", "rich", "line", "none"), default="auto")
    parser.add_argument("--force", action="store_true",
                        help="fly even if the design check says 'not flyable' (recorded as an event)")
    add_vehicle_arguments(parser)
    parser.add_argument("--distributed", action="store_true",
                        help="fly it with one `gcs-ptpf agent` process per vehicle over zenoh "
                             "(gcs-ptpf swarm --mock; docs/distributed.md)")
    parser.add_argument("--in-process", action="store_true",
                        help="run the mock swarm in a thread of this process instead of a child")


def run_demo(mission: Mission, out: Path, speedup: float, *, duration: float | None = None,
             autopilot: str | None = None, figures: bool = True, status: str = "auto",
             in_process: bool = False, events: list[tuple[str, dict[str, Any]]] | None = None,
             **mock_options: object) -> RunResult:
    """Fly ``mission`` against a mock swarm; write the outputs into ``out``.

    The swarm runs in a child process (its own interpreter, as ``sitl-mock`` would) and publishes
    its ground truth through shared memory; ``in_process=True`` runs it in a thread instead.
    """
    from sitl_mock import MockSwarm
    from sitl_mock.process import MockProcess

    kwargs: dict[str, Any] = {"speedup": speedup, "telemetry_rate": mission.flight.rate}
    if autopilot:
        kwargs["autopilot"] = autopilot
    if autopilot == "ardupilot":
        kwargs["transport"] = "both"
    kwargs.update(mock_options)
    # ArduCopter's default GUID_TIMEOUT (3 s) exceeds flight.max_stall (1 s), which `run` refuses:
    # the demo's vehicles are set as a user sets theirs
    kwargs["params"] = {"GUID_TIMEOUT": 1.0, **(kwargs.get("params") or {})}
    swarm: MockSwarm | MockProcess = (MockSwarm.from_mission(mission, **kwargs) if in_process
                                      else MockProcess(mission=mission, **kwargs))
    tlog = out / "run.tlog"
    with swarm, recording(tlog) as writer:
        endpoints = {}
        for i, spec in enumerate(mission.vehicles.specs):
            if autopilot == "ardupilot":
                endpoints[spec.number] = f"tcp:127.0.0.1:{swarm.tcp_port(i)}"
            else:
                endpoints[spec.number] = f"udpin:127.0.0.1:{swarm.send_port(i)}"
        links = open_links(mission, writer.write, endpoints)

        def truth() -> tuple[float, object, object]:
            tr = swarm.truth()
            return tr.t, tr.positions, tr.velocities

        opts = RunOptions(speedup=speedup, clock="vehicle", duration=duration, tlog_path=tlog,
                          truth=truth)  # type: ignore[arg-type]
        result, runner = fly(mission, links, opts, writer, status, events)
    paths = write_outputs(out, result, runner, figures)
    result.tick_stats["paths"] = {k: str(v) for k, v in paths.items()}
    return result


def demo_mission(args: argparse.Namespace) -> Mission:
    """The mission as the demo flies it: on the response of the autopilot the mock plays."""
    mission = apply_vehicle_arguments(load_mission(args.mission), args)
    if args.autopilot == "ardupilot" and getattr(args, "response", None) is None:
        mission = with_response(mission, profile("ardupilot"))
    return mission


def run(args: argparse.Namespace) -> int:
    enable_progress()
    if getattr(args, "distributed", False):
        from gcs_ptpf.agent.swarm import run_swarm, summarise

        speedup = 1.0 if args.realtime else args.speedup
        res = run_swarm(Path(args.mission), args.out, mock=True, speedup=speedup,
                        duration=args.duration, figures=not args.no_figures,
                        status="none" if args.status == "none" else "line")
        return summarise(res, args.out)
    mission = demo_mission(args)
    speedup = 1.0 if args.realtime else args.speedup
    events = preflight(mission, args.force)
    responses = mission.vehicles.response
    mock: dict[str, object] = {}
    if responses is not None and responses[0].name in ("ideal", "px4", "ardupilot"):
        # the mock plays the same named profile with its own, independent dynamics
        mock["response"] = responses[0].name
    result = run_demo(mission, args.out, speedup, duration=args.duration, autopilot=args.autopilot,
                      figures=not args.no_figures, status=args.status, in_process=args.in_process,
                      events=events, **mock)
    m = result.metrics_truth or result.metrics
    v = m["verdict"]
    ok = (v["envelopes_held"] and v["settled_within_rho_inf"] and v["collision_free"]
          and v.get("all_vehicles_completed", True) and v.get("not_oscillating", True))
    print(f"demo: {mission.name} at {speedup:g}x, {m['ticks']} ticks ({m['missed_ticks']} missed); "
          f"judged from the mock's ground truth: violations {m['violations']}, collisions "
          f"{m['collisions']}, max |e|/rho {m['max_xi1']:.3f} (position) {m['max_xi2']:.3f} "
          f"(velocity), settled within rho_inf {v['settled_within_rho_inf']}, "
          f"{v.get('vehicles_completed', '')} -> "
          f"{'PASS' if ok else 'FAIL'}")
    print(f"outputs in {args.out}/: metrics.json, metrics_telemetry.json, figures (*.png), "
          "trajectory.npz/.csv, run.tlog (+ run.tlog.json)")
    return 0 if ok else 1
