"""``gcs-ptpf swarm MISSION [--mock]``: one agent process per vehicle on this machine.

Starts ``gcs-ptpf agent`` for every vehicle (against a mock swarm with ``--mock``, in a child
process as ``gcs-ptpf demo`` runs it), each on its own zenoh peer session on 127.0.0.1 linked
to all the others, prints one status table from their status lines, stops them all on Ctrl-C
(SIGINT to each; they stop their vehicles as ``run`` does), and merges their records into one
report: ``metrics.json`` (judged from the mock's ground truth with ``--mock``),
``metrics_telemetry.json``, the trajectory and the figures, as ``gcs-ptpf run`` writes them
(:mod:`gcs_ptpf.agent.merge`); each agent's own outputs are in ``agent-<N>/``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs_ptpf.cli_types import positive_float
from gcs_ptpf.errors import StartupError
from gcs_ptpf.mission import load_mission

#: wall s between two truth samples of the mock (judging interpolates between them)
TRUTH_EVERY = 0.004
#: wall s the swarm waits beyond the mission for its agents (start-up, handshake, stop)
SLACK = 120.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission TOML file")
    parser.add_argument("--mock", action="store_true", help="fly bundled mock vehicles")
    parser.add_argument("--out", type=Path, help="output folder (default out/swarm-<mission>)")
    parser.add_argument("--speedup", type=positive_float, default=None,
                        help="simulated time per wall second (mock; default 2)")
    parser.add_argument("--duration", type=positive_float, help="fly at most this long [mission s]")
    parser.add_argument("--endpoint", action="append", default=[], metavar="N=CONN",
                        help="vehicle N's connection string (without --mock; repeatable)")
    parser.add_argument("--status", choices=("auto", "line", "none"), default="auto")
    parser.add_argument("--no-figures", action="store_true")
    for name in ("drop", "latency", "jitter"):
        parser.add_argument(f"--{name}", type=float, metavar="X", help=f"test: distributed.{name}")
    parser.add_argument("--seed", type=int, help="test: distributed.seed")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Agent:
    number: int
    proc: subprocess.Popen[str]
    folder: Path
    status: dict[str, Any] = field(default_factory=dict)
    killed_at: float | None = None


@dataclass
class SwarmResult:
    metrics: dict[str, Any]
    metrics_truth: dict[str, Any] | None
    folders: dict[int, Path]
    exit_codes: dict[int, int | None]
    reports: list[dict[str, Any]]
    paths: dict[str, str]
    truth: Any = None
    #: wall s since the call: mock ready, agents started, agents done, mock stopped, merged
    timeline: dict[str, float] = field(default_factory=dict)


def _reader(agent: Agent) -> None:
    assert agent.proc.stdout is not None
    for line in agent.proc.stdout:
        with contextlib.suppress(ValueError):
            agent.status = json.loads(line)


def _table(agents: list[Agent]) -> str:
    rows = ["vehicle    t [s]  max|xi1|  in-nbrs  lost      exact/ticks  extrap  state"]
    for a in agents:
        s = a.status
        state = ("killed" if a.killed_at is not None else
                 "exited" if a.proc.poll() is not None else
                 "flying" if s.get("active", False) else ("out" if s else "starting"))
        rows.append(f"{a.number:>7}  {s.get('t', 0.0):7.2f}  {s.get('xi1', 0.0):8.3f}  "
                    f"{','.join(map(str, s.get('in', []))) or '-':>7}  "
                    f"{','.join(map(str, s.get('lost', []))) or '-':<8}  "
                    f"{s.get('exact', 0):>5}/{s.get('ticks', 0):<5}  {s.get('extrapolated', 0):>6}  {state}")
    return "\n".join(rows)


def _stop_all(agents: list[Agent]) -> None:
    for a in agents:
        if a.proc.poll() is None:
            a.proc.send_signal(signal.SIGINT)
    for a in agents:
        try:
            a.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            a.proc.kill()
            a.proc.wait(timeout=5)


def run_swarm(mission_path: Path, out: Path, *, mock: bool = True, speedup: float = 2.0,
              duration: float | None = None, endpoints: dict[int, str] | None = None,
              agent_args: list[str] | None = None, kill: dict[int, float] | None = None,
              status: str = "none", figures: bool = True, mock_options: dict[str, Any] | None = None,
              timeout: float | None = None, restart: dict[int, float] | None = None) -> SwarmResult:
    """Fly ``mission_path`` with one agent process per vehicle; merge their records into ``out``.

    ``agent_args``: extra ``gcs-ptpf agent`` flags for every agent (``--drop 0.2`` ...).
    ``kill``: vehicle number -> mission s at which its agent is killed outright (SIGKILL; a test
    of losing an agent); ``restart``: vehicle number -> mission s at which its killed agent is
    started again (same command, outputs in ``agent-<N>-rejoin/``). ``mock_options``:
    :class:`~sitl_mock.process.MockProcess` options.
    """
    from gcs_ptpf.agent.merge import merge_records

    t_call = time.monotonic()
    timeline: dict[str, float] = {}
    mission = load_mission(mission_path)
    if duration is not None:
        mission = replace(mission, duration=duration)
    specs = mission.vehicles.specs
    out.mkdir(parents=True, exist_ok=True)
    ports = [free_port() for _ in specs]
    stack = contextlib.ExitStack()
    truth_samples: list[tuple[float, Any, Any]] = []
    stop_truth = threading.Event()
    mp = None
    with stack:
        if mock:
            from sitl_mock.process import MockProcess

            kw: dict[str, Any] = {"speedup": speedup, "telemetry_rate": mission.flight.rate,
                                  "params": {"GUID_TIMEOUT": 1.0}}
            resp = mission.vehicles.response
            if resp is not None and resp[0].name in ("ideal", "px4", "ardupilot"):
                kw["response"] = resp[0].name
            kw.update(mock_options or {})
            mp = stack.enter_context(MockProcess(mission=mission, **kw))

            def sample_truth() -> None:
                while not stop_truth.is_set():
                    tr = mp.truth()
                    if not truth_samples or tr.t > truth_samples[-1][0]:
                        truth_samples.append((tr.t, tr.positions.copy(), tr.velocities.copy()))
                    time.sleep(TRUTH_EVERY)

            sampler = threading.Thread(target=sample_truth, name="swarm-truth", daemon=True)
            sampler.start()
            timeline["mock_ready"] = time.monotonic() - t_call
        agents: list[Agent] = []
        rejoined: list[Agent] = []
        cmds: dict[int, list[str]] = {}
        env = dict(os.environ)
        for i, spec in enumerate(specs):
            folder = out / f"agent-{spec.number}"
            folder.mkdir(parents=True, exist_ok=True)
            cmd = [sys.executable, "-m", "gcs_ptpf.cli", "agent", str(mission_path),
                   "--vehicle", str(spec.number), "--out", str(folder), "--status", "json",
                   "--no-figures", "--zenoh-listen", f"tcp/127.0.0.1:{ports[i]}"]
            for j, p in enumerate(ports):
                if j != i:
                    cmd += ["--zenoh-connect", f"tcp/127.0.0.1:{p}"]
            if mp is not None:
                cmd += ["--endpoint", f"udpin:127.0.0.1:{mp.send_port(i)}", "--speedup", str(speedup),
                        "--clock", "vehicle"]
            elif endpoints and spec.number in endpoints:
                cmd += ["--endpoint", endpoints[spec.number]]
            if duration is not None:
                cmd += ["--duration", str(duration)]
            cmd += agent_args or []
            cmds[spec.number] = cmd
            log = open(folder / "agent.log", "w", encoding="utf-8")  # noqa: SIM115
            stack.callback(log.close)
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
            a = Agent(spec.number, proc, folder)
            threading.Thread(target=_reader, args=(a,), daemon=True).start()
            agents.append(a)
        timeline["agents_started"] = time.monotonic() - t_call
        limit = time.monotonic() + (timeout if timeout is not None else
                                    mission.duration / speedup + SLACK)
        last_table = 0.0
        pending_kill = dict(kill or {})
        pending_restart = dict(restart or {})
        try:
            while any(a.proc.poll() is None for a in agents + rejoined):
                if time.monotonic() > limit:
                    raise StartupError("the swarm did not finish in time (start-up, the mission, "
                                       f"the stop: {limit - t_call:.0f} s)")
                if pending_restart:
                    now_t = max([float(a.status.get("t", 0.0)) for a in agents] or [0.0])
                    for a in [a for a in agents if a.killed_at is not None]:
                        if a.number in pending_restart and now_t >= pending_restart[a.number]:
                            del pending_restart[a.number]
                            folder = out / f"agent-{a.number}-rejoin"
                            cmd = list(cmds[a.number])
                            cmd[cmd.index("--out") + 1] = str(folder)
                            folder.mkdir(parents=True, exist_ok=True)
                            log = open(folder / "agent.log", "w", encoding="utf-8")  # noqa: SIM115
                            stack.callback(log.close)
                            again = Agent(a.number, subprocess.Popen(
                                cmd, stdout=subprocess.PIPE, stderr=log, text=True, env=env), folder)
                            threading.Thread(target=_reader, args=(again,), daemon=True).start()
                            rejoined.append(again)
                if pending_kill:
                    for a in agents:
                        t = a.status.get("t")
                        if a.number in pending_kill and t is not None and t >= pending_kill[a.number]:
                            a.proc.kill()
                            a.killed_at = float(t)
                            del pending_kill[a.number]
                if status != "none" and time.monotonic() - last_table > 2.0:
                    last_table = time.monotonic()
                    print(_table(agents), flush=True)
                time.sleep(0.02)
        except KeyboardInterrupt:
            # Ctrl-C: every agent stops its vehicle (as `run` does on SIGINT) and writes its
            # report; the flight so far is merged below (exit 130, "signal SIGINT")
            _stop_all(agents + rejoined)
        except StartupError:
            _stop_all(agents + rejoined)
            raise
        finally:
            stop_truth.set()
        timeline["agents_done"] = time.monotonic() - t_call
        if status != "none":
            print(_table(agents), flush=True)
    timeline["mock_stopped"] = time.monotonic() - t_call
    truth = None
    if truth_samples:
        truth = (np.array([s[0] for s in truth_samples]), np.stack([s[1] for s in truth_samples]),
                 np.stack([s[2] for s in truth_samples]))
    folders = {a.number: a.folder for a in agents}
    metrics, mt, traj, traj_t, reports = merge_records(mission, folders, truth)
    for report, agent in zip(reports, agents, strict=True):
        if agent.killed_at is not None:
            report["killed_at"] = agent.killed_at
    from gcs_ptpf.sim.outputs import write_run_outputs

    a_max = mission.law.controller.a_max
    paths = write_run_outputs(out, mt or metrics, traj_t or traj, a_max=a_max, figures=figures)
    if mt is not None:
        from gcs_ptpf.metrics import write_metrics

        paths["metrics_telemetry"] = write_metrics(metrics, out / "metrics_telemetry.json")
    timeline["merged"] = time.monotonic() - t_call
    return SwarmResult(metrics, mt, folders, {a.number: a.proc.returncode for a in agents}, reports,
                       {k: str(v) for k, v in paths.items()}, truth, timeline)


def run(args: argparse.Namespace) -> int:
    mission = load_mission(args.mission)
    if not args.mock and not args.endpoint and mission.flight.endpoints == "explicit":
        raise StartupError("give --mock, --endpoint N=CONN per vehicle, or endpoints in the mission")
    eps: dict[int, str] = {}
    for item in args.endpoint:
        num, _, conn = item.partition("=")
        if not num.strip().isdigit() or not conn:
            raise StartupError(f"--endpoint {item!r}: expected N=CONNECTION")
        eps[int(num)] = conn
    extra: list[str] = []
    for name in ("drop", "latency", "jitter", "seed"):
        v = getattr(args, name)
        if v is not None:
            extra += [f"--{name}", str(v)]
    out = args.out or Path("out") / f"swarm-{mission.name}"
    speedup = args.speedup or (2.0 if args.mock else 1.0)
    res = run_swarm(Path(args.mission), out, mock=args.mock, speedup=speedup, duration=args.duration,
                    endpoints=eps, agent_args=extra, status="line" if args.status != "none" else "none",
                    figures=not args.no_figures)
    return summarise(res, out)


def summarise(res: SwarmResult, out: Path) -> int:
    m = res.metrics_truth or res.metrics
    v = m["verdict"]
    ok = bool(v["envelopes_held"] and v["collision_free"] and v.get("all_vehicles_completed", True))
    print(f"swarm: {m['mission']}, {m['vehicle_count']} agents, {m['ticks']} ticks "
          f"({m['missed_ticks']} missed in all); judged from {m['judged_from']}: violations "
          f"{m['violations']}, collisions {m['collisions']}, min separation "
          f"{m.get('min_separation')}, {v.get('vehicles_completed', '')} -> {'PASS' if ok else 'FAIL'}")
    print(f"outputs in {out}/: metrics.json, metrics_telemetry.json, figures, trajectory; "
          "agent-<N>/ per agent")
    if m.get("exit_code") in (130, 143):  # stopped by the operator: as `run` says it
        return int(m["exit_code"])
    return 0 if ok else 1
