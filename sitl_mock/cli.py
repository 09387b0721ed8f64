"""``sitl-mock``: run a swarm of MAVLink mock vehicles from the command line.

Examples::

    sitl-mock --count 6                       # PX4 SITL ports: vehicle i on 14580+i -> 14540+i
    sitl-mock --count 100 --speedup 10        # simulated time 10x faster than the wall clock
    sitl-mock --mission mission_configs/paper.toml --disturbance paper
    sitl-mock --count 3 --autopilot 2:ardupilot --transport both   # vehicle 2 is ArduCopter
    sitl-mock --count 4 --loss 0.1 --latency-ms 2:80 --jitter-ms 2:20

Per-vehicle options take ``VALUE`` (all vehicles) or ``I:VALUE`` (vehicle I, 0-based) and may
be repeated. Every vehicle has its own link (UDP port pair or TCP port); system ids need only be
unique per link, so past 255 vehicles they repeat (``--sysid-base``; ``--endpoints-file`` writes
every vehicle's ports for a ground station). While running: ``kill -USR1 <pid>`` prints a
status line per vehicle; commands on stdin (``--stdin``) or as UDP text datagrams to
``--control-port``: ``status``, ``kill I``, ``silence I``, ``resume I``, ``loss I P``,
``latency I MS``, ``quit`` (``I`` may be ``all``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gcs_ptpf.frames import Geodetic
from sitl_mock import telemetry as tm
from sitl_mock.swarm import (
    ARDUPILOT_TCP_BASE,
    ARDUPILOT_TCP_STEP,
    PX4_LISTEN_BASE,
    PX4_SEND_BASE,
    PX4_SITL_ORIGIN,
    IdealLimits,
    MockSwarm,
)

STREAM_NAMES = {
    "HEARTBEAT": tm.HEARTBEAT, "SYS_STATUS": tm.SYS_STATUS, "GPS_RAW_INT": tm.GPS_RAW_INT,
    "ATTITUDE": tm.ATTITUDE, "LOCAL_POSITION_NED": tm.LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": tm.GLOBAL_POSITION_INT, "GPS_GLOBAL_ORIGIN": tm.GPS_GLOBAL_ORIGIN,
    "POSITION_TARGET_LOCAL_NED": tm.POSITION_TARGET_LOCAL_NED,
    "HOME_POSITION": tm.HOME_POSITION, "EXTENDED_SYS_STATE": tm.EXTENDED_SYS_STATE,
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl-mock", description=(__doc__ or "").splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join((__doc__ or "").splitlines()[2:]),
    )
    g = p.add_argument_group("vehicles")
    g.add_argument("--count", type=int, help="number of vehicles (default 1, or the mission's)")
    g.add_argument("--mission", help="mission TOML: vehicle count, spawn points, origin, plant, "
                   "disturbance and system ids")
    g.add_argument("--autopilot", action="append", default=[], metavar="[I:]px4|ardupilot",
                   help="dialect, for all vehicles or vehicle I (repeatable)")
    g.add_argument("--spacing", type=float, default=3.0,
                   help="default spawn spacing along east, m (without --mission)")
    g.add_argument("--origin", metavar="LAT,LON,ALT",
                   help=f"geodetic origin of the mission frame (default PX4 SITL's "
                        f"{PX4_SITL_ORIGIN.lat},{PX4_SITL_ORIGIN.lon},{PX4_SITL_ORIGIN.alt})")
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a vehicle parameter on every vehicle that has it (repeatable)")
    g.add_argument("--sysid-base", type=int, default=1, metavar="ID",
                   help="system id of vehicle 0; vehicle i gets 1 + (ID - 1 + i) %% 255 (ids "
                        "repeat past 255 vehicles: each has its own link; default 1)")
    g = p.add_argument_group("network")
    g.add_argument("--transport", choices=("udp", "tcp", "both"), default="udp")
    g.add_argument("--base-listen-port", type=_port_or_auto, default="auto", metavar="PORT|auto",
                   help=f"vehicle i listens on this + i (UDP; auto: {PX4_LISTEN_BASE}, or just "
                        f"past the send range when {PX4_LISTEN_BASE} would overlap it, i.e. "
                        f"past 40 vehicles)")
    g.add_argument("--base-send-port", type=int, default=PX4_SEND_BASE,
                   help="vehicle i sends to this + i (UDP, default %(default)s)")
    g.add_argument("--bind", default="127.0.0.1", help="address the vehicles bind")
    g.add_argument("--target", default="127.0.0.1", help="host the vehicles send to")
    g.add_argument("--tcp-base-port", type=int, default=ARDUPILOT_TCP_BASE,
                   help="TCP server of vehicle i on this + step i (default %(default)s)")
    g.add_argument("--tcp-step", type=int, default=ARDUPILOT_TCP_STEP)
    g.add_argument("--endpoints-file", metavar="FILE",
                   help="write every vehicle's index, sysid, autopilot and ports here (JSON)")
    g.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: a 32-byte key (64 hex digits or base64); every frame "
                        "sent is signed, unsigned, badly signed and replayed frames are refused")
    g = p.add_argument_group("simulation")
    g.add_argument("--speedup", type=float, default=1.0,
                   help="simulated seconds per wall second (time_boot_ms is simulated)")
    g.add_argument("--physics-rate", type=float, default=1000.0, help="Hz")
    g.add_argument("--telemetry-rate", type=float, default=50.0,
                   help="LOCAL_POSITION_NED rate, Hz")
    g.add_argument("--rate", action="append", default=[], metavar="MESSAGE=HZ",
                   help="default rate of another stream, e.g. ATTITUDE=50 (0 = off)")
    g.add_argument("--a-max", type=float,
                   help=f"acceleration limit, m/s^2 (default {IdealLimits.a_max:g})")
    g.add_argument("--lag", type=float,
                   help=f"first-order acceleration lag, s (default {IdealLimits.lag:g})")
    g.add_argument("--response", action="append", default=[], metavar="[I:]PROFILE",
                   help="vehicle response: px4, ardupilot, ideal or a profile TOML file "
                        "(default: the autopilot each vehicle plays; --a-max/--lag act on ideal)")
    g.add_argument("--disturbance", choices=("none", "paper", "gusts"),
                   help="d_i(t) (default none, or the mission's)")
    g.add_argument("--gust-amplitude", type=float, default=1.0, help="m/s^2 per axis")
    g.add_argument("--seed", type=int, default=0, help="seed for gusts and packet loss")
    g.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    g = p.add_argument_group("faults (per vehicle: VALUE or I:VALUE)")
    g.add_argument("--loss", action="append", default=[], metavar="[I:]P",
                   help="drop this fraction of packets, each way")
    g.add_argument("--latency-ms", action="append", default=[], metavar="[I:]MS")
    g.add_argument("--jitter-ms", action="append", default=[], metavar="[I:]MS")
    g = p.add_argument_group("control")
    g.add_argument("--status-interval", type=float, default=0.0,
                   help="print status lines every this many wall seconds (0 = only on SIGUSR1)")
    g.add_argument("--control-port", type=int, help="UDP port for text control commands")
    g.add_argument("--stdin", action="store_true", help="read control commands from stdin")
    return p


def _port_or_auto(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number or 'auto', got {text!r}") from None


def listen_base(listen: int | str | None, send: int | None, count: int) -> int | None:
    """The UDP listen base: ``auto`` is PX4 SITL's 14580 unless the send range would overlap it
    (more than 40 vehicles with the default 14540), then the first port past the send range."""
    if listen != "auto":
        return listen if listen is None else int(listen)
    if send is None or send + count <= PX4_LISTEN_BASE or PX4_LISTEN_BASE + count <= send:
        return PX4_LISTEN_BASE
    return send + count


def per_vehicle(specs: list[str], count: int, default: Any, convert: Callable[[str], Any],
                name: str) -> list[Any]:
    """Expand ``VALUE`` / ``I:VALUE`` specs (comma lists allowed) into one value per vehicle."""
    values = [default] * count
    for spec in specs:
        for part in spec.split(","):
            part = part.strip()
            if not part:
                continue
            if ":" in part:
                idx, val = part.split(":", 1)
                i = int(idx)
                if not 0 <= i < count:
                    raise SystemExit(f"sitl-mock: {name}: vehicle {i} out of range 0..{count - 1}")
                values[i] = convert(val)
            else:
                values = [convert(part)] * count
    return values


def _key_value(specs: list[str], name: str) -> dict[str, float]:
    out = {}
    for s in specs:
        if "=" not in s:
            raise SystemExit(f"sitl-mock: {name} expects NAME=VALUE, got {s!r}")
        k, v = s.split("=", 1)
        out[k.strip()] = float(v)
    return out


def _mission_options(args: argparse.Namespace) -> tuple[int | None, dict[str, Any], Any, Any]:
    """(count, swarm keyword arguments, plant, disturbance) from ``--mission`` (if any)."""
    count = args.count
    disturbance: Any = args.disturbance
    if not args.mission:
        return count, {}, None, disturbance
    from gcs_ptpf.mission import load_mission

    m = load_mission(args.mission)
    if count is not None and count != m.vehicles.count:
        raise SystemExit(f"sitl-mock: --count {count} but the mission has "
                         f"{m.vehicles.count} vehicles")
    kwargs: dict[str, Any] = {"spawn": m.vehicles.spawn, "origin": m.origin,
                              "sysids": list(m.vehicles.sysids)}
    if disturbance is None:
        disturbance = m.make_disturbance()
    if not args.autopilot:
        args.autopilot = [",".join(
            f"{i}:{s.autopilot}" for i, s in enumerate(getattr(m.vehicles, "specs", ()))
            if s.autopilot in ("px4", "ardupilot"))]
    return m.vehicles.count, kwargs, m.vehicles.plant, disturbance


def _plant_limits(args: argparse.Namespace, plant: Any) -> Any:
    """The ideal response's limits: the mission's, or IdealLimits, with --a-max / --lag."""
    if args.a_max is None and args.lag is None and plant is not None:
        return plant
    base = plant if plant is not None else IdealLimits()
    return dataclasses.replace(
        base, a_max=base.a_max if args.a_max is None else args.a_max,
        lag=base.lag if args.lag is None else args.lag, ground=True,
    )


def _stream_rates(args: argparse.Namespace) -> dict[int, float]:
    rates = {}
    for k, v in _key_value(args.rate, "--rate").items():
        if k.upper() not in STREAM_NAMES:
            raise SystemExit(f"sitl-mock: --rate: unknown stream {k!r}; "
                             f"choose from {', '.join(STREAM_NAMES)}")
        rates[STREAM_NAMES[k.upper()]] = v
    return rates


def swarm_from_args(args: argparse.Namespace) -> MockSwarm:
    """Build the swarm the command line describes."""
    count, kwargs, plant, disturbance = _mission_options(args)
    count = 1 if count is None else count
    if "spawn" not in kwargs:
        spawn = np.zeros((count, 3))
        spawn[:, 0] = args.spacing * np.arange(count)
        kwargs["spawn"] = spawn
    if args.origin:
        lat, lon, alt = (float(x) for x in args.origin.split(","))
        kwargs["origin"] = Geodetic(lat, lon, alt)
    dparams = {"amplitude": args.gust_amplitude} if disturbance == "gusts" else None
    return MockSwarm(
        count,
        sysid_base=args.sysid_base,
        autopilot=per_vehicle(args.autopilot, count, "px4", str, "--autopilot"),
        transport=args.transport,
        bind=args.bind,
        target_host=args.target,
        base_listen_port=listen_base(args.base_listen_port, args.base_send_port, count),
        base_send_port=args.base_send_port,
        base_tcp_port=args.tcp_base_port,
        tcp_step=args.tcp_step,
        speedup=args.speedup,
        physics_rate=args.physics_rate,
        telemetry_rate=args.telemetry_rate,
        stream_rates=_stream_rates(args),
        plant=_plant_limits(args, plant),
        response=(per_vehicle(args.response, count, None, str, "--response")
                  if args.response else None),
        disturbance=disturbance,
        disturbance_params=dparams,
        loss=per_vehicle(args.loss, count, 0.0, float, "--loss"),
        latency_ms=per_vehicle(args.latency_ms, count, 0.0, float, "--latency-ms"),
        jitter_ms=per_vehicle(args.jitter_ms, count, 0.0, float, "--jitter-ms"),
        seed=args.seed,
        params=_key_value(args.param, "--param"),
        signing_key=_signing_key(args.signing_key),
        **kwargs,
    )


def _signing_key(path: str | None) -> bytes | None:
    if path is None:
        return None
    from gcs_ptpf.mavlink.signing import load_signing_key

    try:
        return load_signing_key(path, "--signing-key")
    except ValueError as e:
        raise SystemExit(f"sitl-mock: {e}") from None


def control(swarm: MockSwarm, line: str) -> str:
    """Execute one text control command; returns the reply (``quit`` returns ``"quit"``)."""
    words = line.split()
    if not words:
        return ""
    cmd, rest = words[0].lower(), words[1:]
    try:
        if cmd == "status":
            return "\n".join(swarm.status_lines())
        if cmd == "quit":
            return "quit"
        if cmd in ("kill", "silence", "resume") and rest:
            i = None if rest[0] == "all" else int(rest[0])
            getattr(swarm, cmd)(i)
            return f"ok {cmd} {rest[0]}"
        if cmd in ("loss", "latency", "jitter") and len(rest) == 2:
            i = None if rest[0] == "all" else int(rest[0])
            key = {"loss": "loss", "latency": "latency_ms", "jitter": "jitter_ms"}[cmd]
            swarm.set_faults(i, **{key: float(rest[1])})
            return f"ok {cmd} {rest[0]} {rest[1]}"
    except (ValueError, IndexError, KeyError) as e:
        return f"error: {e}"
    return f"error: unknown command {line.strip()!r}"


def print_endpoints(swarm: MockSwarm, args: argparse.Namespace) -> None:
    """The first vehicles' endpoints on stdout; all of them in ``--endpoints-file``."""
    n = swarm.count
    for i in range(min(n, 3)):
        where = []
        if swarm.transport in ("udp", "both"):
            where.append(f"udp listen {args.bind}:{swarm.listen_port(i)} -> "
                         f"{args.target}:{swarm.send_port(i)}")
        if swarm.transport in ("tcp", "both"):
            where.append(f"tcp {args.bind}:{swarm.tcp_port(i)}")
        print(f"vehicle {i}: sysid {swarm.sysids[i]} {swarm.dialects[i]} {'; '.join(where)}")
    if n > 3:
        print(f"... {n} vehicles (ports continue by +1; TCP by +{args.tcp_step})")
    if args.endpoints_file:
        Path(args.endpoints_file).write_text(json.dumps(
            {"bind": args.bind, "target": args.target, "vehicles": swarm.endpoints_table()},
            indent=1) + "\n")
        print(f"endpoints of all {n} vehicles: {args.endpoints_file}")
    sys.stdout.flush()


def install_signals(quit_flag: threading.Event, status_flag: threading.Event) -> None:
    """SIGINT/SIGTERM stop the swarm, SIGUSR1 prints the status lines."""
    def on_signal(signum: int, frame: object) -> None:
        if signum == getattr(signal, "SIGUSR1", None):
            status_flag.set()
        else:
            quit_flag.set()

    with contextlib.suppress(ValueError):  # not the main thread (tests calling main())
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        if hasattr(signal, "SIGUSR1"):
            signal.signal(signal.SIGUSR1, on_signal)


Lines = Callable[[], tuple[str, Callable[[str], None]] | None]


def serve_control(swarm: MockSwarm, lines: Lines, quit_flag: threading.Event) -> None:
    """Answer control commands from ``lines`` (a line and how to reply) until ``quit``."""
    while not quit_flag.is_set():
        item = lines()
        if item is None:
            return
        line, reply = item
        out = control(swarm, line)
        if out == "quit":
            quit_flag.set()
            reply("ok quit")
            return
        if out:
            reply(out)


def _stdin_lines() -> tuple[str, Callable[[str], None]] | None:
    line = sys.stdin.readline()
    if not line:
        return None
    return line, lambda s: print(s, flush=True)


def _udp_lines(sock: socket.socket, quit_flag: threading.Event) -> Lines:
    def lines() -> tuple[str, Callable[[str], None]] | None:
        while not quit_flag.is_set():
            try:
                data, addr = sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:
                return None

            def reply(text: str, to: Any = addr) -> None:
                sock.sendto(text.encode()[:65000], to)

            return data.decode("utf-8", "replace"), reply
        return None
    return lines


def start_control(swarm: MockSwarm, args: argparse.Namespace,
                  quit_flag: threading.Event) -> socket.socket | None:
    """Control threads for ``--stdin`` and ``--control-port``; returns the UDP socket."""
    sources: list[Lines] = []
    if args.stdin:
        sources.append(_stdin_lines)
    ctl_sock = None
    if args.control_port is not None:
        ctl_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ctl_sock.bind((args.bind, args.control_port))
        ctl_sock.settimeout(0.2)
        sources.append(_udp_lines(ctl_sock, quit_flag))
    for lines in sources:
        threading.Thread(target=serve_control, args=(swarm, lines, quit_flag),
                         daemon=True).start()
    return ctl_sock


def stop_condition(swarm: MockSwarm, args: argparse.Namespace, quit_flag: threading.Event,
                   status_flag: threading.Event) -> Callable[[], bool]:
    """What the loop asks between iterations: print status when due; stop at --duration/quit."""
    next_status = time.monotonic() + args.status_interval if args.status_interval > 0 else None

    def until() -> bool:
        nonlocal next_status
        if status_flag.is_set() or (next_status is not None and time.monotonic() >= next_status):
            status_flag.clear()
            if next_status is not None:
                next_status = time.monotonic() + args.status_interval
            print("\n".join(swarm.status_lines()), flush=True)
        if args.duration is not None and swarm.sim_time >= args.duration:
            return True
        return quit_flag.is_set()
    return until


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        swarm = swarm_from_args(args)
    except OSError as e:
        print(f"sitl-mock: cannot open the vehicles' ports: {e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"sitl-mock: {e}", file=sys.stderr)
        return 2
    print_endpoints(swarm, args)
    quit_flag = threading.Event()
    status_flag = threading.Event()
    install_signals(quit_flag, status_flag)
    ctl_sock = start_control(swarm, args, quit_flag)

    def behind(lag: float) -> None:
        print(f"sitl-mock: warning: {lag * 1e3:.0f} ms behind real time x {args.speedup:g}",
              file=sys.stderr, flush=True)

    swarm.on_behind = behind
    try:
        swarm.run_forever(stop_condition(swarm, args, quit_flag, status_flag), freeze_gc=True)
    except KeyboardInterrupt:
        pass
    finally:
        quit_flag.set()
        swarm.close()
        if ctl_sock is not None:
            ctl_sock.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
