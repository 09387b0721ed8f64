"""Command-line overrides of a mission's vehicle response and setpoint mode, shared by commands.

``simulate``, ``check``, ``tune``, ``run`` and ``demo`` accept ``--response PROFILE|FILE.toml``
(every vehicle's response), ``--setpoint MODE`` and ``--predict`` / ``--no-predict``, so the
same mission can be judged on another vehicle without editing it.
"""

from __future__ import annotations

import argparse
import tomllib
from dataclasses import replace
from pathlib import Path

from gcs_ptpf.config_reader import Section, default_of
from gcs_ptpf.errors import MissionError, UserError
from gcs_ptpf.mission import FlightSpec, Mission, _response
from gcs_ptpf.response import PROFILES, SETPOINT_MODES, ResponseModel
from gcs_ptpf.response import profile as named_profile


def add_vehicle_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--response", metavar="PROFILE|FILE", default=None,
                        help=f"every vehicle's response: {', '.join(PROFILES)} or a TOML file with "
                             "the [vehicles.response] keys (default: the mission's)")
    parser.add_argument("--setpoint", choices=SETPOINT_MODES, default=None,
                        help="what is sent to the vehicles (default: the mission's flight.setpoint, "
                             f"{default_of(FlightSpec, 'setpoint')} unless it says)")
    parser.add_argument("--predict", dest="predict", action="store_true", default=None,
                        help="act on the state predicted over the response's dead time + lag")
    parser.add_argument("--no-predict", dest="predict", action="store_false",
                        help="act on the measured state")


def load_response(spec: str, mission: Mission) -> ResponseModel:
    """A profile name, or a TOML file holding ``[vehicles.response]`` keys (or them at top level)."""
    if spec in PROFILES:
        return named_profile(spec)
    p = Path(spec)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"--response: {spec!r} is neither a profile ({', '.join(PROFILES)}) nor a "
                        f"readable TOML file: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"--response: {spec}: not valid TOML: {exc}") from exc
    table = data.get("vehicles", {}).get("response", data)
    try:
        return _response(Section(table, "response", str(p)), None, mission.vehicles.plant)
    except MissionError as exc:
        raise UserError(str(exc)) from exc


def apply_vehicle_arguments(mission: Mission, args: argparse.Namespace) -> Mission:
    """The mission with the command line's ``--response``/``--setpoint``/``--predict`` applied."""
    spec = getattr(args, "response", None)
    if spec is not None:
        mission = with_response(mission, load_response(spec, mission))
    fl = mission.flight
    setpoint = getattr(args, "setpoint", None)
    predict = getattr(args, "predict", None)
    if setpoint is not None or predict is not None:
        fl = replace(fl, setpoint=setpoint or fl.setpoint,
                     predict=fl.predict if predict is None else predict)
        mission = replace(mission, flight=fl)
    return mission


def with_response(mission: Mission, model: ResponseModel) -> Mission:
    """Every vehicle of ``mission`` with response ``model``."""
    veh = replace(mission.vehicles, response=tuple(model for _ in mission.vehicles.specs))
    return replace(mission, vehicles=veh)
