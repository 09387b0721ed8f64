"""``gcs-ptpf missions``: the shipped missions, by name, with their description.

Every command that takes a mission accepts one of these names in place of a path
(``gcs-ptpf check paper_flight``); gcs_ptpf/shipped.py finds them in a checkout or a wheel.
"""

from __future__ import annotations

import argparse

from gcs_ptpf.shipped import missions_dir, shipped_missions


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--paths", action="store_true", help="also print each mission's file")


def run(args: argparse.Namespace) -> int:
    missions = shipped_missions()
    if not missions:
        print(f"no shipped missions found in {missions_dir()}")
        return 1
    width = max(len(m.name) for m in missions)
    for m in missions:
        line = f"{m.name:<{width}}  {m.description}"
        print(f"{line}\n{'':<{width}}  {m.path}" if args.paths else line)
    example = next((m.name for m in missions if m.name == "paper_flight"), missions[0].name)
    print(f"\n(in {missions_dir()}; use a name in place of a path: gcs-ptpf check {example})")
    return 0
