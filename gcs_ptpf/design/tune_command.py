"""``gcs-ptpf tune MISSION.toml --rate HZ --a-max A``: propose a flyable set of gains/envelopes."""

from __future__ import annotations

import argparse

from gcs_ptpf.cli_types import nonnegative_float, nonnegative_int, positive_float, positive_or_inf
from gcs_ptpf.design.check import platform_for
from gcs_ptpf.design.tune import describe, tune
from gcs_ptpf.mission import load_mission
from gcs_ptpf.vehicle_options import add_vehicle_arguments, apply_vehicle_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission TOML file (start, reference, graph are kept)")
    parser.add_argument("--rate", type=positive_float, help="control rate [Hz] (default: [check].rate)")
    parser.add_argument("--a-max", type=positive_or_inf, help="acceleration limit [m/s^2] (default: [check])")
    parser.add_argument("--lag", type=nonnegative_float, help="actuator lag [s] (default: [check].lag)")
    add_vehicle_arguments(parser)
    parser.add_argument("--delay", type=nonnegative_int, help="transport delay [samples] (default: [check])")


def run(args: argparse.Namespace) -> int:
    mission = apply_vehicle_arguments(load_mission(args.mission), args)
    platform = platform_for(mission, args.rate, args.a_max, args.lag, args.delay)
    proposal = tune(mission, platform)
    print(describe(proposal, platform, mission))
    return 0 if proposal is not None else 1
