"""``gcs-ptpf run MISSION.toml``: fly a mission over MAVLink (PX4 offboard / ArduPilot guided)."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gcs_ptpf.autopilots import names as autopilot_names
from gcs_ptpf.cli_types import positive_float
from gcs_ptpf.errors import StartupError
from gcs_ptpf.live.runner import LiveRunner, RunOptions, RunResult, write_sidecar
from gcs_ptpf.live.status import StatusView
from gcs_ptpf.mavlink.endpoints import check_endpoint, endpoint_problem, repeated_on_a_link
from gcs_ptpf.mavlink.link import VehicleLink
from gcs_ptpf.mission import Mission, load_mission
from gcs_ptpf.tlog.writer import TlogWriter
from gcs_ptpf.vehicle_options import add_vehicle_arguments, apply_vehicle_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission TOML file")
    parser.add_argument("--out", type=Path, help="output folder (default out/run-<mission>-<time>)")
    parser.add_argument("--endpoint", action="append", default=[], metavar="N=CONN",
                        help="override vehicle N's pymavlink connection string (repeatable)")
    parser.add_argument("--autopilot", choices=("auto", *autopilot_names()), default=None,
                        help="override the autopilot of every vehicle (default: detect)")
    parser.add_argument("--speedup", type=positive_float, default=1.0,
                        help="the vehicles' clock runs this much faster than real time (SITL)")
    parser.add_argument("--clock", choices=("wall", "vehicle"), default=None,
                        help="mission time source (default: vehicle when --speedup != 1)")
    parser.add_argument("--widen-rho0", action="store_true",
                        help="widen rho0 to cover the initial errors instead of refusing to start")
    parser.add_argument("--land", action="store_true", help="land every vehicle at the end")
    parser.add_argument("--duration", type=positive_float, help="fly at most this long [mission s]")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--status", choices=("auto", "rich", "line", "none"), default="auto")
    parser.add_argument("--force", action="store_true",
                        help="fly even if the design check says 'not flyable' for the mission's "
                             "response (recorded as an event)")
    parser.add_argument("--no-identify", action="store_true",
                        help="do not identify the vehicles' response from the log after the flight")
    parser.add_argument("--signing-key", metavar="FILE",
                        help="MAVLink 2 signing key file (32 bytes: 64 hex digits or base64); "
                             "overrides flight.signing_key")
    add_vehicle_arguments(parser)


def open_links(mission: Mission, recorder: Any, endpoints: dict[int, str] | None = None,
               autopilot: str | None = None, signing_key: str | None = None) -> list[VehicleLink]:
    """One :class:`VehicleLink` per vehicle, from the mission (and overrides); ``signing_key``
    (a key file, else the mission's flight.signing_key) signs every link."""
    from gcs_ptpf.mavlink.signing import load_signing_key, mission_signing_key

    endpoints = endpoints or {}
    links = []
    try:
        conns = resolve_endpoints(mission, endpoints)  # every string checked before any is opened
        key = (load_signing_key(signing_key, "--signing-key") if signing_key
               else mission_signing_key(mission.flight.signing_key, mission.source))
        for i, spec in enumerate(mission.vehicles.specs):
            ep = conns[i]
            ap = autopilot if autopilot not in (None, "auto") else (
                spec.autopilot if spec.autopilot != "auto" else None)
            links.append(VehicleLink(i, ep, spec.sysid, mission.flight.gcs_system_id, ap, recorder,
                                     signing_key=key))
    except (ConnectionError, ValueError) as exc:
        for link in links:
            link.close()
        raise StartupError(str(exc)) from exc
    return links


def parse_endpoint_flags(items: list[str], mission: Mission) -> dict[int, str]:
    """``--endpoint N=CONN`` items -> {N: CONN}; one-line :class:`StartupError` on a bad item."""
    numbers = [spec.number for spec in mission.vehicles.specs]
    endpoints: dict[int, str] = {}
    for item in items:
        num, _, conn = item.partition("=")
        if not num.strip().isdigit() or not conn:
            raise StartupError(f"--endpoint {item!r}: expected N=CONNECTION, e.g. 1=udpin:0.0.0.0:14540")
        n = int(num)
        if n not in numbers:
            raise StartupError(f"--endpoint {item!r}: the mission has {len(numbers)} vehicles "
                               f"(numbers {_ranges(numbers)}); there is no vehicle {n}")
        problem = endpoint_problem(conn)
        if problem is not None:
            raise StartupError(f"--endpoint {item!r}: {problem}")
        endpoints[n] = conn
    return endpoints


def _ranges(numbers: list[int]) -> str:
    ns = sorted(numbers)
    if ns and ns == list(range(ns[0], ns[-1] + 1)):
        return f"{ns[0]}..{ns[-1]}" if len(ns) > 1 else str(ns[0])
    return ", ".join(map(str, ns))


def resolve_endpoints(mission: Mission, endpoints: dict[int, str]) -> list[str]:
    """Each vehicle's connection string, all validated (and system ids checked) before any link
    opens; raises :class:`ValueError` naming the flag or field."""
    conns = []
    for i, spec in enumerate(mission.vehicles.specs):
        if not 1 <= spec.sysid <= 255:  # the parser never gives one (ids cycle 1..255), an API might
            raise ValueError(f"vehicle {spec.number}: system id {spec.sysid} is outside MAVLink's 1..255")
        if spec.number in endpoints:
            ep, where = endpoints[spec.number], f"--endpoint {spec.number}="
        else:
            ep = mission.flight.endpoint_for(i, spec.endpoint)
            where = f"{mission.source}: vehicle {spec.number} endpoint"
        check_endpoint(ep, where)
        conns.append(ep)
    # system ids need only be unique per link (docs/missions.md, "More than 255 vehicles")
    for ep, sysid, idx in repeated_on_a_link(mission.vehicles.sysids, conns):
        numbers = ", ".join(str(mission.vehicles.specs[i].number) for i in idx)
        raise ValueError(f"vehicles {numbers} share endpoint {ep!r} and system id {sysid}: "
                         "ids must be unique per link")
    return conns


@contextlib.contextmanager
def recording(path: Path) -> Iterator[TlogWriter]:
    path.parent.mkdir(parents=True, exist_ok=True)
    w = TlogWriter(path)
    try:
        yield w
    finally:
        w.close()


def preflight(mission: Mission, force: bool) -> list[tuple[str, dict[str, Any]]]:
    """Refuse a mission whose design check is "not flyable" for its declared response.

    Returns the events to record (a forced start); raises :class:`StartupError` naming the
    failed checks otherwise. Nothing is armed before this passes.
    """
    from gcs_ptpf.design.check import check_mission

    print(f"pre-flight design check of {mission.name} on its declared response ...", flush=True)
    report = check_mission(mission)
    failed = [f for f in report.findings if not f.ok]
    if not failed:
        print(f"pre-flight check: {report.verdict} ({report.response}, {report.setpoint} setpoints)")
        return []
    names = "; ".join(f"{f.name}: {f.detail}" for f in failed[:3])
    if not force:
        raise StartupError(f"the design check says {report.verdict} for {report.response} with "
                           f"{report.setpoint} setpoints ({names}); fix the mission or pass --force")
    print(f"warning: flying a mission the check calls {report.verdict} (--force): {names}",
          file=sys.stderr)
    return [("forced_unflyable", {"verdict": report.verdict, "failed": [f.name for f in failed]})]


def fly(mission: Mission, links: list[VehicleLink], options: RunOptions, writer: TlogWriter,
        status: str = "auto", events: list[tuple[str, dict[str, Any]]] | None = None,
        ) -> tuple[RunResult, LiveRunner]:
    """Run the live loop with a status view; the links are closed afterwards."""
    runner = LiveRunner(mission, links, options, writer)
    for kind, info in events or []:
        runner.event(kind, **info)
    view = StatusView(status)
    runner.status_cb = view.update
    try:
        with view:
            result = runner.run()
    finally:
        for link in links:
            link.close()
    return result, runner


def write_outputs(out: Path, result: RunResult, runner: LiveRunner, figures: bool) -> dict[str, Path]:
    from gcs_ptpf.sim.outputs import write_run_outputs

    a_max = runner.mission.law.controller.a_max
    metrics = result.metrics_truth or result.metrics
    traj = result.truth_trajectory or result.trajectory
    paths = write_run_outputs(out, metrics, traj, a_max=a_max, figures=figures)
    if result.metrics_truth is not None:
        from gcs_ptpf.metrics import write_metrics

        paths["metrics_telemetry"] = write_metrics(result.metrics, out / "metrics_telemetry.json")
    if result.tlog_path is not None:
        side = Path(str(result.tlog_path) + ".json")
        write_sidecar(runner, side)
        paths["tlog"] = result.tlog_path
        paths["sidecar"] = side
    return paths


class _StderrNow(logging.StreamHandler):
    """Writes to the *current* sys.stderr: under the rich status view that is its proxy, which
    prints above the live table instead of through it."""

    def emit(self, record: logging.LogRecord) -> None:
        self.stream = sys.stderr
        super().emit(record)


def enable_progress() -> None:
    """Warnings, and the live loop's start-up/stop progress lines (gcs_ptpf.live.progress), on
    stderr: what it connects to, which vehicle it still waits for and why, the handshake, the stop."""
    root = logging.getLogger()
    if not any(isinstance(h, _StderrNow) for h in root.handlers):
        handler = _StderrNow()
        handler.setFormatter(logging.Formatter("%(message)s"))
        root.addHandler(handler)
        if root.level == logging.NOTSET or root.level > logging.WARNING:
            root.setLevel(logging.WARNING)
    logging.getLogger("gcs_ptpf.live.progress").setLevel(logging.INFO)


def run(args: argparse.Namespace) -> int:
    enable_progress()
    mission = apply_vehicle_arguments(load_mission(args.mission), args)
    endpoints = parse_endpoint_flags(args.endpoint, mission)
    try:
        resolve_endpoints(mission, endpoints)  # refuse a bad connection string before the check
    except ValueError as exc:
        raise StartupError(str(exc)) from exc
    events = preflight(mission, args.force)
    out = args.out or Path("out") / f"run-{mission.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    clock = args.clock or ("vehicle" if args.speedup != 1.0 else "wall")
    tlog = out / "run.tlog"
    with recording(tlog) as writer:
        links = open_links(mission, writer.write, endpoints, args.autopilot, args.signing_key)
        opts = RunOptions(speedup=args.speedup, clock=clock, widen_rho0=args.widen_rho0,
                          land=True if args.land else None, duration=args.duration, tlog_path=tlog)
        result, runner = fly(mission, links, opts, writer, args.status, events)
    paths = write_outputs(out, result, runner, not args.no_figures)
    _summary(result, paths)
    if not args.no_identify:
        compare_response(mission, tlog)
    return int(result.metrics.get("exit_code", 0))  # 0 / 3 some lost / 4 all out (runner.exit_code)


#: relative difference between identified and declared dead time / lag that earns a warning
RESPONSE_TOLERANCE = 0.30


def compare_response(mission: Mission, tlog: Path) -> list[str]:
    """Identify each vehicle's response from the flight's own log; warn where it differs.

    Only acceleration setpoints carry the commanded acceleration the fit needs (in the reference
    modes the autopilot's own feedback adds to the feed-forward), so other modes are skipped.
    """
    if mission.flight.setpoint != "accel" or mission.vehicles.response is None:
        return []
    if len(set(mission.vehicles.sysids)) != mission.vehicles.count:
        # past 255 vehicles ids repeat across links, and the .tlog records no link
        print("response identification skipped: system ids repeat across links")
        return []
    try:
        from gcs_ptpf.identify import identify_response

        fits = identify_response(str(tlog))
    except Exception as exc:  # a short or quiet flight cannot be fitted: say so, never fail the run
        print(f"response identification skipped: {exc}")
        return []
    warnings = []
    by_sysid = {s.sysid: (s, mission.vehicles.response[i]) for i, s in enumerate(mission.vehicles.specs)}
    for sysid, fit in fits.items():
        if sysid not in by_sysid:
            continue
        spec, declared = by_sysid[sysid]
        for key in ("dead_time_s", "lag_s"):
            got, want = getattr(fit, key), getattr(declared, key)
            for k, ax in enumerate("xyz"):
                g, w = float(got[k]), float(want[k])
                if max(abs(g), abs(w)) > 0.01 and abs(g - w) > RESPONSE_TOLERANCE * max(abs(w), 1e-3):
                    warnings.append(f"vehicle {spec.number} axis {ax}: identified {key} = {g:.3f} s, "
                                    f"declared {w:.3f} s ({declared.name})")
    for line in warnings:
        print(f"warning: response differs from the declared one: {line}", file=sys.stderr)
    return warnings


def _summary(result: RunResult, paths: dict[str, Path]) -> None:
    m = result.metrics_truth or result.metrics
    v = m["verdict"]
    print(f"{m['ticks']} ticks ({m['missed_ticks']} missed), stop: {m['stop_reason']}; judged from "
          f"{m['judged_from']}: violations {m['violations']}, collisions {m['collisions']}, max xi1 "
          f"{m['max_xi1']:.3f}, max xi2 {m['max_xi2']:.3f}, settled {v['settled_within_rho_inf']}; "
          f"{v.get('vehicles_completed', '')}", file=sys.stdout)
    for out_v in m.get("vehicles_out", []):
        print(f"  vehicle {out_v['vehicle']} out at t = {out_v['t']:.2f} s at {out_v.get('position')}: "
              f"{out_v['reason']} (not judged after)")
    print("wrote: " + ", ".join(str(p) for p in sorted({str(p) for p in paths.values()})))
