"""``gcs-ptpf simulate MISSION``: integrate a mission offline and write what the run shows.

One run writes ``metrics.json``, ``trajectory.npz``, ``trajectory.csv`` and the figures
(:mod:`gcs_ptpf.figures`) into ``--out`` (default ``out/<mission name>``); ``--ablation`` adds
the constant-envelope run (``rho = rho0``, the paper's Fig. 8) as ``metrics_ablation.json`` and
``ablation_errors.png``. ``--seeds K`` instead runs K random starts in one vectorised batch and
writes their distribution to ``montecarlo.json`` (no record, no figures).

The exit code says whether the run ran, not whether the law held: 0 also for a bad verdict
(printed clearly, and on stderr under ``--quiet``); 2 for an unusable mission (the dispatcher
turns :class:`~gcs_ptpf.errors.UserError` into 2).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from gcs_ptpf.cli_types import nonnegative_int, positive_float, positive_int
from gcs_ptpf.errors import UserError
from gcs_ptpf.metrics import write_metrics
from gcs_ptpf.mission import Mission, load_mission
from gcs_ptpf.sim.outputs import jsonable, write_run_outputs
from gcs_ptpf.sim.startup import StartUp, outputs_line, process_age, rate_line
from gcs_ptpf.vehicle_options import add_vehicle_arguments, apply_vehicle_arguments

#: at most this many vehicles get a row in the summary table (the worst ones)
TABLE_ROWS = 20
#: up to this many obstacles get a distance column each; more get one "worst clearance" column
MAX_OBSTACLE_COLUMNS = 3
#: what each verdict key means, for the printed verdict
VERDICT_TEXT = {
    "envelopes_held": "|ξ| < 1",
    "settled_within_rho_inf": "settled within ρ∞",
    "settling_reached": "settling time reached",
    "collision_free": "collision free (birds and vehicles)",
    "within_a_max": "|u| <= a_max",
    "all_finite": "finite commands",
    "not_oscillating": "saturated <= 5 % after settling",
}

ProgressFactory = Callable[[str, float], Callable[[float, float], None] | None]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``simulate`` options (called by :mod:`gcs_ptpf.cli`)."""
    parser.add_argument("mission", metavar="MISSION", type=Path, help="mission TOML file")
    parser.add_argument("--out", metavar="DIR", type=Path, default=None,
                        help="output directory (default: out/<mission name>)")
    parser.add_argument("--no-avoidance", action="store_true",
                        help="fly without the collision-avoidance term")
    parser.add_argument("--ablation", action="store_true",
                        help="also run with constant envelopes rho = rho0 (paper Fig. 8): "
                             "metrics_ablation.json and ablation_errors.png")
    parser.add_argument("--duration", metavar="S", type=positive_float, default=None,
                        help="simulated seconds (default: the mission's duration)")
    parser.add_argument("--seeds", metavar="K", type=positive_int, default=None,
                        help="Monte Carlo: K random starts from the mission's spawn box; "
                             "writes montecarlo.json only")
    parser.add_argument("--seed-base", metavar="B", type=nonnegative_int, default=0,
                        help="first seed of --seeds (default %(default)s)")
    parser.add_argument("--no-figures", action="store_true", help="do not render PNG figures")
    parser.add_argument("--quiet", action="store_true",
                        help="print nothing but a failed verdict (on stderr)")
    parser.add_argument("--lose", metavar="VEHICLE@T", action="append", default=[],
                        help="vehicle VEHICLE (1-based) is lost at T s: out of the formation, "
                             "the graph repaired (docs/graph-repair.md); repeatable")
    add_vehicle_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Run the simulation(s) the arguments ask for; 0 when the run completed."""
    from rich.console import Console

    if args.seeds is not None and args.ablation:
        raise UserError("--ablation cannot be combined with --seeds (the batch has no record)")
    if args.seeds is not None and args.lose:
        raise UserError("--lose cannot be combined with --seeds (one run at a time)")
    loading = time.perf_counter()
    # the interpreter and the imports so far (also of the console script and the dispatcher)
    startup = StartUp(process_age(), 0.0)
    mission = apply_vehicle_arguments(load_mission(args.mission), args)
    startup.mission_s = time.perf_counter() - loading
    from gcs_ptpf.sim.losses import parse_loss

    try:
        args.losses = [parse_loss(text, mission.vehicles.count) for text in args.lose]
    except ValueError as exc:
        raise UserError(str(exc)) from None
    out = Path(args.out) if args.out is not None else Path("out") / _safe_name(mission.name)
    avoidance = False if args.no_avoidance else None
    console = Console()
    if not console.is_terminal:
        # a log or a pipe does not wrap; give the tables room instead of squeezing cells
        console = Console(width=max(console.width, 120))
    live = console.is_terminal and not args.quiet  # bars and spinners only for a person
    if args.seeds is not None:
        return _run_batch(mission, args, out, avoidance, console, live, startup)
    return _run_single(mission, args, out, avoidance, console, live, startup)


def _safe_name(name: str) -> str:
    """A mission name as one directory name: no separators, no '..', never empty."""
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")
    return cleaned or "mission"


@contextmanager
def _progress(console: Any, enabled: bool) -> Iterator[ProgressFactory]:
    """A factory of progress callbacks (simulated seconds) on a rich bar, or of None."""
    if not enabled:
        yield lambda _description, _total: None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    columns = (
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:6.1f}/{task.total:.1f} s simulated"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console) as bar:

        def factory(description: str, total: float) -> Callable[[float, float], None]:
            task = bar.add_task(description, total=total)

            def update(t: float, total: float) -> None:
                bar.update(task, completed=t, total=total)

            return update

        yield factory


@contextmanager
def _status(console: Any, enabled: bool, text: str) -> Iterator[None]:
    """A spinner while the outputs are written (figures take a second or two)."""
    if not enabled:
        yield
        return
    with console.status(text):
        yield


def _a_max(mission: Mission) -> float:
    """The command limit drawn on the figures: the law's, else the vehicles' (inf: none)."""
    a = float(mission.law.controller.a_max)
    return a if math.isfinite(a) else float(mission.vehicles.plant.a_max)


def _run_single(mission: Mission, args: argparse.Namespace, out: Path, avoidance: bool | None,
                console: Any, live: bool, startup: StartUp | None = None) -> int:
    startup = startup or StartUp(None, 0.0)
    imported = time.perf_counter()
    from gcs_ptpf.sim.simulator import simulate

    duration = args.duration if args.duration is not None else mission.duration
    # the bars must be gone before the tables print, or rich interleaves them
    with _progress(console, live) as track:
        began = time.perf_counter()
        startup.imports_late_s = began - imported
        res = simulate(mission, avoidance=avoidance, duration=args.duration,
                       progress=track(mission.name, duration), lose=getattr(args, "losses", ()))
        startup.account(res, time.perf_counter() - began)
        abl = None
        if args.ablation:
            began = time.perf_counter()
            abl = simulate(mission, avoidance=avoidance, duration=args.duration, ablation=True,
                           progress=track(f"{mission.name} ρ = ρ0", duration))
            startup.ablation_s = time.perf_counter() - began
    writing = time.perf_counter()
    with _status(console, live, f"writing {out}"):
        field_paths = {}
        if mission.spray is not None:  # a field job: coverage from the flown tracks
            from gcs_ptpf.field.report import add_field_outputs

            field_paths = add_field_outputs(mission, res.metrics, res.trajectory, out,
                                            figures=not args.no_figures)
        paths = write_run_outputs(out, res.metrics, res.trajectory, a_max=_a_max(mission),
                                  ablation=abl.trajectory if abl is not None else None,
                                  figures=not args.no_figures)
        if abl is not None:
            paths["metrics_ablation"] = write_metrics(jsonable(abl.metrics),
                                                      out / "metrics_ablation.json")
    outputs = time.perf_counter() - writing
    verdict = res.metrics["verdict"]
    if args.quiet:
        _verdict_to_stderr(verdict)
        return 0
    console.print(startup.line(), highlight=False, soft_wrap=True)
    console.print(rate_line(res, mission.name, mission.control_rate), highlight=False, soft_wrap=True)
    console.print(_vehicle_table(res.metrics, _a_max(mission)))
    console.print(f"violations {res.metrics['violations']} samples, collisions "
                  f"{res.metrics['collisions']} samples, peak |u| {_f(res.metrics['peak_accel'])} m/s², "
                  f"avoidance episodes {len(res.metrics.get('avoidance_intervals', []))}")
    console.print(_separation_line(res.metrics))
    for line in _loss_lines(res.metrics):
        console.print(line)
    if "coverage" in res.metrics:
        m = res.metrics
        console.print(f"spray: coverage {100 * m['coverage']:.2f} %, overlap {100 * m['overlap']:.2f}"
                      f" %, off-field {m['off_field_m2']:.1f} m², largest gap "
                      f"{m['largest_gap_m2']:.2f} m²")
        paths.update(field_paths)
    if abl is not None:
        console.print(_ablation_line(res.metrics, abl.metrics))
    _print_verdict(console, verdict)
    _print_paths(console, paths)
    console.print(outputs_line(outputs, startup.ablation_s, figures=not args.no_figures),
                  highlight=False, soft_wrap=True)
    return 0


def _run_batch(mission: Mission, args: argparse.Namespace, out: Path, avoidance: bool | None,
               console: Any, live: bool, startup: StartUp | None = None) -> int:
    startup = startup or StartUp(None, 0.0)
    imported = time.perf_counter()
    from gcs_ptpf.sim.simulator import simulate_batch

    duration = args.duration if args.duration is not None else mission.duration
    with _progress(console, live) as track:
        began = time.perf_counter()
        startup.imports_late_s = began - imported
        res = simulate_batch(mission, args.seeds, seed_base=args.seed_base, avoidance=avoidance,
                             duration=args.duration,
                             progress=track(f"{mission.name} x {args.seeds} seeds", duration))
        startup.account(res, time.perf_counter() - began)
    summary = jsonable(res.metrics)
    path = write_metrics(summary, out / "montecarlo.json")
    if args.quiet:
        _verdict_to_stderr(summary["verdict"])
        return 0
    console.print(startup.line(), highlight=False, soft_wrap=True)
    console.print(rate_line(res, f"{mission.name} x {args.seeds} seeds "
                                 f"({args.seeds * mission.vehicles.count} vehicles)",
                            mission.control_rate), highlight=False, soft_wrap=True)
    console.print(_distribution_table(summary))
    console.print(f"runs with violations {summary['runs_with_violations']}/{args.seeds}, "
                  f"not settled {summary['runs_not_settled']}/{args.seeds}, "
                  f"with collisions {summary['runs_with_collisions']}/{args.seeds}, "
                  f"with separation violations {summary['runs_with_separation_violations']}/"
                  f"{args.seeds} (< {summary['separation']:g} m)")
    _print_verdict(console, summary["verdict"])
    _print_paths(console, {"montecarlo": path})
    return 0


# ---------------------------------------------------------------------------------------------
# printing


def _f(x: float | None, digits: int = 2) -> str:
    """A metric for a table cell: None (NaN in the JSON) as '-', the JSON's ±1e308 as ±inf."""
    if x is None:
        return "-"
    if abs(x) >= 1e308:
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits}f}"


def _factor(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.1f}x"


def _cells(values: dict[str, float | None], bad: Callable[[str, float | None], bool]) -> str:
    """'x y z' values in one cell, the bad ones in red."""
    parts = []
    for ax in "xyz":
        v = values.get(ax)
        text = _f(v)
        parts.append(f"[bold red]{text}[/]" if bad(ax, v) else text)
    return " ".join(parts)


def _vehicle_table(metrics: dict[str, Any], a_max: float) -> Any:
    """Per vehicle: max |ξ1|, |ξ2| per axis, final error vs ρ∞, clearances, peak |u|."""
    from rich import box
    from rich.table import Table

    vehicles = metrics["vehicles"]

    def worst(v: dict[str, Any]) -> float:
        xs = [x for key in ("max_xi1", "max_xi2") for x in v[key].values() if x is not None]
        return max(xs, default=math.inf)

    shown = vehicles
    if len(vehicles) > TABLE_ROWS:
        shown = sorted(vehicles, key=worst, reverse=True)[:TABLE_ROWS]
    rho_inf = vehicles[0]["rho_inf"] if vehicles else {}
    obstacles = vehicles[0]["obstacles"] if vehicles else []
    per_obstacle = len(obstacles) <= MAX_OBSTACLE_COLUMNS
    # short headers, no outer edge: 6 vehicles x 2 obstacles fit an 80-column terminal; the
    # bounds the cells are judged against go in the caption
    table = Table(title="per vehicle (red: bound broken)", title_justify="left",
                  box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, caption_justify="left")
    table.add_column("UAV", justify="right", no_wrap=True)
    table.add_column("max|ξ1| x y z", no_wrap=True)
    table.add_column("max|ξ2| x y z", no_wrap=True)
    table.add_column("final|e| x y z", no_wrap=True)
    if per_obstacle:
        for o in obstacles:
            table.add_column(f"d ob{o['obstacle']}", justify="right", no_wrap=True, min_width=5)
    elif obstacles:
        table.add_column("min d-R (ob)", justify="right", no_wrap=True, min_width=12)
    table.add_column("peak|u|", justify="right", no_wrap=True, min_width=7)
    notes = [f"final |e| (m): after the settling time, bound ρ∞ = "
             f"{' '.join(_f(rho_inf.get(a), 2) for a in 'xyz')}"]
    if obstacles:
        radii = ", ".join(f"ob{o['obstacle']} {_f(o['radius'])}" for o in obstacles[:8])
        more = ", ..." if len(obstacles) > 8 else ""
        notes.append(f"d (m): closest approach, bound R = {radii}{more}")
    notes.append("peak |u| (m/s²)" + (f": bound a_max = {a_max:g}" if math.isfinite(a_max) else ""))

    def xi_bad(_ax: str, v: float | None) -> bool:
        return v is None or v >= 1.0

    for v in shown:
        ri = v["rho_inf"]

        def final_bad(ax: str, e: float | None, ri: dict[str, Any] = ri) -> bool:
            return e is None or ri.get(ax) is None or e >= ri[ax]

        row = [str(v["vehicle"]), _cells(v["max_xi1"], xi_bad), _cells(v["max_xi2"], xi_bad),
               _cells(v["final_error"], final_bad)]
        clear = [(o["min_distance"] - o["radius"], o) for o in v["obstacles"]
                 if o["min_distance"] is not None and o["radius"] is not None]
        if per_obstacle:
            for o in v["obstacles"]:
                d, r = o["min_distance"], o["radius"]
                text = _f(d)
                row.append(f"[bold red]{text}[/]" if d is not None and r is not None and d < r else text)
        elif obstacles:
            if clear:
                c, o = min(clear, key=lambda item: item[0])
                text = f"{_f(c)} ({o['obstacle']})"
                row.append(f"[bold red]{text}[/]" if c < 0 else text)
            else:
                row.append("-")
        peak = v["peak_accel"]
        over = peak is not None and math.isfinite(a_max) and peak > a_max * (1 + 1e-9)
        row.append(f"[bold red]{_f(peak)}[/]" if over else _f(peak))
        table.add_row(*row)
    if len(shown) < len(vehicles):
        notes.append(f"the {len(shown)} worst of {len(vehicles)} vehicles; all in metrics.json")
    table.caption = "\n".join(notes)
    return table


def _distribution_table(summary: dict[str, Any]) -> Any:
    """The Monte Carlo distribution: one row per per-seed worst value."""
    from rich.table import Table

    labels = {
        "max_xi1": "max |ξ1| (< 1)",
        "max_xi2": "max |ξ2| (< 1)",
        "final_error_over_rho_inf": "final |e| / ρ∞ (< 1)",
        "min_clearance_to_radius": "min distance - R, m (> 0)",
        "min_separation": f"min vehicle distance, m (>= {summary['separation']:g})",
    }
    table = Table(title=f"{summary['seeds']} seeds from {summary['seed_base']}, worst per seed",
                  title_justify="left")
    table.add_column("metric")
    stats = ("min", "p50", "p90", "p99", "max", "mean")
    for s in stats:
        table.add_column(s, justify="right")
    for key, dist in summary["distribution"].items():
        table.add_row(labels.get(key, key), *(_f(dist.get(s), 3) for s in stats))
    return table


def _separation_line(m: dict[str, Any]) -> str:
    if m.get("min_separation") is None:
        return "vehicle separation: no two vehicles airborne together"
    a, b = m["min_separation_pair"]
    return (f"vehicle separation: min {_f(m['min_separation'])} m (vehicles {a} and {b} at "
            f"t = {_f(m['min_separation_t'])} s) against {m['separation']:g} m; "
            f"{m['separation_violations']} samples x pairs below it, {m['vehicle_collisions']} "
            f"below 2 radius")


def _loss_lines(m: dict[str, Any]) -> list[str]:
    """One line per graph repair of a ``--lose`` run (docs/graph-repair.md)."""
    lines = []
    for e in m.get("events", []):
        if e["kind"] != "graph_repair":
            continue
        heard = [f"{a['to']} now hears {a['from']}" for a in e["edges_added"]]
        pins = [f"{p['vehicle']} pinned" for p in e["pinned"]]
        lost = ", ".join(map(str, e["lost"]))
        lines.append(f"t = {e['t']:.2f} s: lost {lost}; graph repaired: "
                     f"{'; '.join(heard + pins) or 'no change needed'}")
    return lines


def _ablation_line(metrics: dict[str, Any], ablation: dict[str, Any]) -> str:
    def final(m: dict[str, Any]) -> str:
        errs = [e for v in m["vehicles"] for e in v["final_error"].values() if e is not None]
        return _f(max(errs)) if errs else "-"

    return (f"ablation (ρ = ρ0): largest final |e| {final(ablation)} m vs {final(metrics)} m "
            f"with the PTPF; violations {ablation['violations']}, collisions {ablation['collisions']}")


def _failed(verdict: dict[str, Any]) -> list[str]:
    return [VERDICT_TEXT.get(k, k) for k, ok in verdict.items() if not ok]


def _print_verdict(console: Any, verdict: dict[str, Any]) -> None:
    failed = _failed(verdict)
    if failed:
        console.print(f"[bold red]verdict: FAIL[/] - not met: {', '.join(failed)}")
    else:
        console.print("[bold green]verdict: PASS[/] - " + ", ".join(VERDICT_TEXT.get(k, k) for k in verdict))


def _verdict_to_stderr(verdict: dict[str, Any]) -> None:
    failed = _failed(verdict)
    if failed:
        print(f"gcs-ptpf simulate: verdict: FAIL - not met: {', '.join(failed)}", file=sys.stderr)


def _print_paths(console: Any, paths: dict[str, Path]) -> None:
    console.print("written:")
    for path in paths.values():
        console.print(f"  {path}", highlight=False, soft_wrap=True)
