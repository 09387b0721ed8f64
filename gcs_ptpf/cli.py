"""``gcs-ptpf``: the command line. Each sub-command lives in its own module, imported on use.

A command module exposes ``add_arguments(parser)`` and ``run(args) -> int``; importing it only
when it is chosen keeps ``gcs-ptpf check`` free of MAVLink and plotting imports.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from gcs_ptpf.errors import UserError

#: sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("gcs_ptpf.sim.command", "integrate a mission offline; metrics, trajectories, figures"),
    "check": ("gcs_ptpf.design.command", "pre-flight design check of a mission's rate, gains, envelopes"),
    "tune": ("gcs_ptpf.design.tune_command", "propose flyable gains/envelopes for a rate and a_max"),
    "run": ("gcs_ptpf.live.command", "fly a mission over MAVLink (PX4 offboard / ArduPilot guided)"),
    "demo": ("gcs_ptpf.live.demo", "fly the flyable paper mission against bundled mock vehicles"),
    "agent": ("gcs_ptpf.agent.command", "fly one vehicle of a distributed swarm (its law over zenoh)"),
    "swarm": ("gcs_ptpf.agent.swarm", "start one agent per vehicle on this machine; one report"),
    "replay": ("gcs_ptpf.replay", "re-run the controller on a .tlog, or summarise it"),
    "playback": ("gcs_ptpf.tlog.playback", "serve a .tlog's telemetry on UDP as if live"),
    "identify": ("gcs_ptpf.identify_command", "fit each vehicle's response to acceleration setpoints"),
    "missions": ("gcs_ptpf.missions_command", "list the shipped missions (usable by name)"),
    "plan": ("gcs_ptpf.field.plan", "plan a spraying mission from a field boundary (GeoJSON/KML)"),
}


def version() -> str:
    """The installed distribution's version (importlib.metadata); "unknown" from a bare tree."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("gcs-ptpf")
    except PackageNotFoundError:
        return "unknown (not installed)"


class _VersionAction(argparse.Action):
    """``-V``: looks the version up only when asked (importlib.metadata and the installed
    distribution's files cost every command's start-up otherwise)."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str = "show the version and exit") -> None:
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        print(f"gcs-ptpf {version()}")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcs-ptpf", description=__doc__.splitlines()[0])
    parser.add_argument("-V", "--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    top = build_parser()
    if not argv:
        top.print_usage(sys.stderr)
        print(f"gcs-ptpf: error: a command is required: {', '.join(COMMANDS)} (gcs-ptpf --help)",
              file=sys.stderr)
        return 2
    if argv[0] in ("-h", "--help"):
        top.print_help()
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"gcs-ptpf {version()}")
        return 0
    name = argv[0]
    if name not in COMMANDS:
        top.error(f"unknown command {name!r}; choose from {', '.join(COMMANDS)}")
    module_name, help_text = COMMANDS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"gcs-ptpf {name}", description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    try:
        return int(module.run(args) or 0)
    except UserError as exc:
        print(f"gcs-ptpf {name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into `head` and closed: not an error of ours
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
