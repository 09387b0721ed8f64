"""``gcs-ptpf check MISSION.toml``: the pre-flight design check (:mod:`gcs_ptpf.design.check`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gcs_ptpf.cli_types import nonnegative_float, nonnegative_int, positive_float, positive_or_inf
from gcs_ptpf.design.check import CheckReport, check_mission, format_report, platform_for
from gcs_ptpf.mission import load_mission
from gcs_ptpf.vehicle_options import add_vehicle_arguments, apply_vehicle_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission TOML file")
    parser.add_argument("--rate", type=positive_float,
                        help="control rate to check at [Hz] (default: [check].rate)")
    parser.add_argument("--a-max", type=positive_or_inf,
                        help="acceleration limit [m/s^2] (default: [check].a_max)")
    parser.add_argument("--lag", type=nonnegative_float,
                        help="actuator lag time constant [s] (default: [check].lag)")
    add_vehicle_arguments(parser)
    parser.add_argument("--delay", type=nonnegative_int,
                        help="transport delay in control samples (default: [check])")
    parser.add_argument("--no-sim", action="store_true", help="skip the closed-loop simulation")
    parser.add_argument("--json", type=Path, help="also write the report as JSON here")
    parser.add_argument("--figure", type=Path,
                        help="draw the simulated flight's vehicle separation here (PNG)")


def run(args: argparse.Namespace) -> int:
    mission = apply_vehicle_arguments(load_mission(args.mission), args)
    platform = platform_for(mission, args.rate, args.a_max, args.lag, args.delay)
    if args.figure is not None:
        args.figure.parent.mkdir(parents=True, exist_ok=True)
    report = check_mission(mission, platform, simulate_flight=not args.no_sim,
                           figure=None if args.no_sim else args.figure)
    _print(report)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report.as_dict(), indent=2) + "\n", encoding="utf-8")
    return 0 if report.flyable else 1


def _print(report: CheckReport) -> None:
    if not sys.stdout.isatty():
        print(format_report(report))
        return
    from rich.console import Console
    from rich.table import Table

    p = report.platform
    t = Table(title=f"design check: {report.mission} at {p.rate:g} Hz, |u| <= {p.a_max:g} m/s^2, "
                    f"lag {p.lag:g} s, delay {p.delay_steps}")
    t.add_column("check")
    t.add_column("")
    t.add_column("detail", overflow="fold")
    for f in report.findings:
        t.add_row(f.name, "[green]ok[/]" if f.ok else "[red]FAIL[/]", f.detail)
    c = Console()
    c.print(t)
    c.print(f"verdict: [bold {'green' if report.flyable else 'red'}]{report.verdict}[/]")
