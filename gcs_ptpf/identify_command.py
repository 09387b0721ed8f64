"""``gcs-ptpf identify LOG.tlog [--vehicle N] [--json FILE] [--figure FILE.png]``.

Fits each vehicle's response to acceleration setpoints (dead time, first-order lag, linear drag,
optional jerk limit and clamp; :mod:`gcs_ptpf.identify`), prints a table and the
``[vehicles.response]`` TOML block to paste into a mission. Axes are the mission's ENU axes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs_ptpf.cli_types import system_id
from gcs_ptpf.errors import UserError
from gcs_ptpf.identify import KEEP_GAIN, VehicleFit, identify_response, response_toml


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="telemetry log (.tlog) with acceleration setpoints")
    parser.add_argument("--vehicle", type=system_id, metavar="N", help="only this system id")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the fits as JSON")
    parser.add_argument("--figure", type=Path, metavar="FILE.png",
                        help="measured vs predicted velocity per axis")
    parser.add_argument("--segments", type=Path, metavar="FILE",
                        help="step/chirp schedule (default: LOG.segments.json if present)")
    parser.add_argument("--detect", action="store_true",
                        help="ignore any schedule and detect the fit windows from the setpoints")
    parser.add_argument("--clock", choices=("boot", "arrival"), default="boot",
                        help="telemetry sample times: the vehicle's time_boot_ms mapped onto the "
                             "log clock (default), or the tlog arrival stamps")


def _fmt(v: float | None, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def print_fits(fits: dict[int, VehicleFit]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if not console.is_terminal:  # piped or captured: do not wrap the table at 80 columns
        console = Console(width=120)
    for sysid, fit in fits.items():
        table = Table(title=f"vehicle {sysid}: response to acceleration setpoints (ENU axes)")
        for col in ("axis", "dead s", "lag s", "dead+lag", "drag 1/s", "jerk m/s3", "a_max",
                    "a_peak", "R^2", "rmse m/s", "samples", "chirp R^2"):
            table.add_column(col, justify="left" if col == "axis" else "right")
        for a in fit.axes:
            table.add_row(
                a.axis, _fmt(a.dead_time_s), _fmt(a.lag_s), _fmt(a.delay_s), _fmt(a.drag_per_s, 2),
                _fmt(a.jerk_max, 2), _fmt(a.a_max, 2), _fmt(a.a_peak, 2), _fmt(a.r2, 4),
                _fmt(a.rmse, 3), str(a.samples), _fmt(a.validation_r2, 3),
            )
        console.print(table)
        for a in fit.axes:
            model = f"model {' + '.join(('dead', 'lag', *a.terms))}; " if a.fitted else "not fitted: "
            console.print(f"  {a.axis}: {model}{a.note}", highlight=False)
    print(f"(an extra term is kept only if it cuts the RMS velocity error by > {KEEP_GAIN:.0%})")
    for fit in fits.values():
        print()
        print(response_toml(fit))


def write_figure(fits: dict[int, VehicleFit], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(fits)
    fig, axes = plt.subplots(3, n, figsize=(10 * n, 8), squeeze=False)
    for j, (sysid, fit) in enumerate(fits.items()):
        for i, a in enumerate(fit.axes):
            ax = axes[i][j]
            for k, (t, vm, vp) in enumerate(fit.traces[i]):
                ax.plot(t, vm, color="C0", lw=1.0, label="measured" if k == 0 else None)
                ax.plot(t, vp, color="C1", lw=1.0, ls="--", label="model" if k == 0 else None)
            title = f"vehicle {sysid} {a.axis}"
            if a.fitted:
                title += f": dead {a.dead_time_s:.3f} s, lag {a.lag_s:.3f} s, R^2 {a.r2:.3f}"
            else:
                title += f": {a.note}"
            ax.set_title(title, fontsize=9)
            ax.set_ylabel(f"v{a.axis} m/s")
            ax.grid(alpha=0.3)
            if fit.traces[i]:
                ax.legend(fontsize=8, loc="upper right")
        axes[2][j].set_xlabel("vehicle time, s (time_boot_ms clock)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if args.detect and args.segments:
        raise UserError("--detect and --segments exclude each other")
    if args.segments is not None and not args.segments.is_file():
        raise UserError(f"{args.segments}: no such schedule file")
    segments: Path | bool | None = False if args.detect else args.segments
    fits = identify_response(args.log, args.vehicle, segments=segments, clock=args.clock)
    print_fits(fits)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"log": str(args.log), "axes": "ENU (x = East, y = North, z = Up)",
               "vehicles": {str(s): f.as_dict() for s, f in fits.items()}}
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.json}")
    if args.figure:
        write_figure(fits, args.figure)
        print(f"wrote {args.figure}")
    return 0
