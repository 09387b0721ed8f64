"""Missions: a TOML file validated into one typed, immutable :class:`Mission`.

The defaults live in the tables' dataclasses and only there (the core parameter classes,
the specs below and gcs_ptpf/mission_fields.py; docs/missions.md documents every field and a
test checks it against them); ``mission_configs/`` holds worked examples, starting with the
paper's study. Errors name the field
(``section.key``) and the reason. The check ``|e(0)| < rho0`` is done here, per vehicle and
axis, because the paper's guarantee needs it (Theorem 2).
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.autopilots import names as autopilot_names
from gcs_ptpf.config_reader import Section, default_of, field_key, read_fields, read_key, table_fields
from gcs_ptpf.core.avoidance import AvoidanceParams
from gcs_ptpf.core.controller import ControllerParams
from gcs_ptpf.core.envelope import Envelope
from gcs_ptpf.core.filters import FilterParams
from gcs_ptpf.core.law import LawConfig
from gcs_ptpf.core.obstacles import KINDS, ObstacleField, as_obstacle_field
from gcs_ptpf.core.reference import LineReference, PathReference, Reference
from gcs_ptpf.core.topology import Graph, TopologyError
from gcs_ptpf.disturbance import Disturbance, GustDisturbance, PaperDisturbance, make_disturbance
from gcs_ptpf.errors import MissionError
from gcs_ptpf.frames import Geodetic
from gcs_ptpf.mavlink.endpoints import default_sysid, repeated_on_a_link
from gcs_ptpf.mission_fields import DEFAULT_ORIGIN as DEFAULT_ORIGIN  # re-exported (core/warmup.py)
from gcs_ptpf.mission_fields import (
    AvoidanceTable,
    ControlTable,
    EnvelopeTable,
    FormationTable,
    LineTable,
    MissionTable,
    ObstacleTable,
    RandomSpawn,
    ReferenceTable,
    SimulationTable,
    SpawnTable,
    TopologyTable,
    VehiclesTable,
)
from gcs_ptpf.plant import PlantParams
from gcs_ptpf.response import SETPOINT_MODES, ResponseModel
from gcs_ptpf.response import override as response_override
from gcs_ptpf.response import profile as response_profile

#: ``flight.endpoints = "ardupilot-sitl"``: instance k on TCP 5760 + 10 k (PX4's is FlightSpec's)
ARDUPILOT_SITL_BASE_PORT = 5760
#: m: the default ``vehicles.separation`` is the collision distance 2 radius plus this (position
#: error and downwash)
SEPARATION_MARGIN_M = 0.5
#: Hz: above this control rate a design check assumes CheckSpec's rate (a flyable MAVLink one)
CHECK_RATE_MAX = 200.0
#: Hz: the live loop's highest rate (above it the default flight.rate is FlightSpec's)
FLIGHT_RATE_MAX = 400.0


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle: number (1-based), MAVLink identity and endpoint, spawn, formation slot."""

    number: int
    sysid: int
    spawn: NDArray[np.float64]
    delta: NDArray[np.float64]
    gamma: NDArray[np.float64]
    endpoint: str | None = None
    autopilot: str = "auto"  # "auto", "px4", "ardupilot"
    local_origin: Geodetic | None = None  # configured local origin (no GPS), geodetic
    local_offset: NDArray[np.float64] | None = None  # ... or as a mission-frame ENU offset
    response: ResponseModel | None = None  # ``[[vehicle]] response``: overrides the fleet's


@dataclass(frozen=True)
class VehicleSet:
    """All vehicles, with arrays stacked for the vectorised law."""

    specs: tuple[VehicleSpec, ...] = field(metadata={"toml": False})
    plant: PlantParams = field(metadata={"toml": False})
    #: random spawn: (low, high, min_spacing, assign)
    spawn_box: tuple[NDArray[np.float64], NDArray[np.float64], float, str] | None = field(
        default=None, metadata={"toml": False})
    #: m: body radius (a sphere around the centre); docs/missions.md
    radius: float = field(default=0.5, metadata={"gt": 0})
    #: m: minimum centre distance wanted between two vehicles
    separation: float = field(default=1.5, metadata={"gt": 0, "derived": "2 radius + 0.5"})
    #: m: a pair is judged once both are at or above this Z
    airborne_height: float = field(default=0.5, metadata={
        "allow_inf": True, "derived": "0.5 with `ground`, else -inf"})
    #: per vehicle, from ``[vehicles.response]`` (``None``: the legacy plant, ``a_max`` + ``lag``)
    response: tuple[ResponseModel, ...] | None = field(default=None, metadata={
        "kind": "table", "doc": "none (the `a_max`/`lag` plant)"})
    #: ``[vehicles.params]``: autopilot ("px4", "ardupilot") -> parameter name -> value
    params: dict[str, dict[str, float]] = field(default_factory=dict, metadata={
        "kind": "table", "doc": "none"})

    @property
    def count(self) -> int:
        return len(self.specs)

    @property
    def spawn(self) -> NDArray[np.float64]:
        return np.array([v.spawn for v in self.specs]).reshape(-1, 3)

    @property
    def delta(self) -> NDArray[np.float64]:
        return np.array([v.delta for v in self.specs]).reshape(-1, 3)

    @property
    def gamma(self) -> NDArray[np.float64]:
        return np.array([v.gamma for v in self.specs]).reshape(-1, 3)

    @property
    def sysids(self) -> list[int]:
        return [v.sysid for v in self.specs]


@dataclass(frozen=True)
class DisturbanceSpec:
    """``[disturbance]``: the model's name; its keys are the model's fields (PaperDisturbance's
    ``scale``, GustDisturbance's ``amplitude`` ...)."""

    kind: str = field(default="none", metadata={"choices": ("none", "paper", "gusts")})
    params: dict[str, Any] = field(default_factory=dict, metadata={"toml": False})

    def build(self, count: int, indices: NDArray[np.float64] | None = None) -> Disturbance:
        params = dict(self.params)
        if self.kind == "paper" and indices is not None:
            params["indices"] = indices
        return make_disturbance(self.kind, count, **params)


@dataclass(frozen=True)
class CheckSpec:
    """What the pre-flight design check assumes about the flight platform (``[check]``; by
    default the mission's own platform, hence the derived defaults)."""

    rate: float = field(default=50.0, metadata={
        "gt": 0, "derived": "`control.rate` (50 above 200 Hz)"})
    #: m/s^2: ~ what a multirotor gives; the paper's a_max
    a_max: float = field(default=10.0, metadata={"gt": 0, "derived": "`vehicles.a_max` (10 when inf)"})
    lag: float = field(default=0.0, metadata={"ge": 0, "derived": "`vehicles.lag`"})
    delay_steps: int = field(default=1, metadata={
        "minimum": 0, "maximum": 10, "derived": "max(1, `simulation.delay_steps`)"})
    v_max: float = field(default=math.inf, metadata={
        "gt": 0, "allow_inf": True, "derived": "`controller.v_max`"})


@dataclass(frozen=True)
class FlightSpec:
    """Live-loop settings (``gcs-ptpf run``): the ``[flight]`` table, read in this order."""

    #: Hz: the live loop's rate
    rate: float = field(default=50.0, metadata={
        "gt": 0, "le": FLIGHT_RATE_MAX, "derived": "`control.rate` (50 above 400 Hz)"})
    telemetry_timeout: float = field(default=0.5, metadata={"gt": 0})  # s
    heartbeat_timeout: float = field(default=10.0, metadata={"gt": 0})  # s
    #: s: PX4's setpoint stream before OFFBOARD (PX4 docs: > 1 s at > 2 Hz)
    stream_before_offboard: float = field(default=1.2, metadata={"ge": 1.0})
    gcs_system_id: int = field(default=255, metadata={"minimum": 1, "maximum": 255})
    #: "mission": the law lifts off from the ground; "autopilot"
    takeoff: str = field(default="mission", metadata={"choices": ("mission", "autopilot")})
    takeoff_height: float = field(default=2.5, metadata={"gt": 0})
    end_action: str = field(default="hold", metadata={"choices": ("hold", "land")})
    geofence_min: NDArray[np.float64] = field(default_factory=lambda: np.full(3, -math.inf),
                                              metadata={"key": "geofence.min"})
    geofence_max: NDArray[np.float64] = field(default_factory=lambda: np.full(3, math.inf),
                                              metadata={"key": "geofence.max"})
    widen_rho0: bool = False
    adsb_obstacles: bool = False
    adsb_radius: float = field(default=5.0, metadata={"gt": 0})
    #: s: an aircraft not heard of for this long is dropped
    adsb_timeout: float = field(default=3.0, metadata={"gt": 0})
    #: s (wall) for every vehicle's position and EKF origin
    ready_timeout: float = field(default=60.0, metadata={"gt": 0})
    #: ArduPilot hold: "position" (GUIDED at the spot) or "loiter"
    hold: str = field(default="position", metadata={"choices": ("position", "loiter")})
    #: s: the longest offboard-loss timeout a vehicle may have
    max_stall: float = field(default=1.0, metadata={"gt": 0, "allow_inf": True})
    signing_key: str = ""  # file with a 32-byte MAVLink 2 signing key (hex or base64)
    endpoints: str = field(default="px4-sitl", metadata={
        "choices": ("px4-sitl", "ardupilot-sitl", "explicit")})
    base_port: int = field(default=14540, metadata={
        "minimum": 1, "maximum": 65535, "derived": "14540 (`ardupilot-sitl`: 5760)"})
    host: str = "127.0.0.1"
    #: what is sent (gcs_ptpf.core.setpoint): "accel", "velocity+accel", "position+velocity+accel"
    setpoint: str = field(default="accel", metadata={"choices": SETPOINT_MODES})
    predict: bool = False  # act on the state predicted over the response's dead time + lag
    #: reference modes: |p_r - P| <= leash_m per axis
    leash_m: float = field(default=1.0, metadata={"gt": 0, "allow_inf": True})
    #: |v_r - Q| <= leash_m_s per axis
    leash_m_s: float = field(default=1.5, metadata={"gt": 0, "allow_inf": True})
    #: m/s^3: |du/dt| of the command sent (norm)
    jerk_max: float = field(default=math.inf, metadata={"gt": 0, "allow_inf": True})

    def endpoint_for(self, index: int, override: str | None = None) -> str:
        """pymavlink connection string of vehicle ``index`` (0-based)."""
        if override:
            return override
        if self.endpoints == "px4-sitl":
            return f"udpin:0.0.0.0:{self.base_port + index}"
        if self.endpoints == "ardupilot-sitl":
            return f"tcp:{self.host}:{self.base_port + 10 * index}"
        raise ValueError(f"vehicle {index + 1} has no endpoint and flight.endpoints is 'explicit'")


@dataclass(frozen=True)
class DistributedSpec:
    """One agent per vehicle over zenoh (``[distributed]``, docs/distributed.md)."""

    prefix: str = "ptpf"  # keys <prefix>/<mission>/<vehicle>/...
    #: s (mission): a neighbour's message older is extrapolated
    max_age: float = field(default=0.1, metadata={"gt": 0})
    #: s (mission): a neighbour silent this long is lost
    loss_timeout: float = field(default=0.5, metadata={"gt": 0})
    #: s (mission): how long a tick waits for a neighbour's message
    wait: float = field(default=0.01, metadata={"ge": 0})
    #: s (mission) after the last agent is ready
    start_margin: float = field(default=1.0, metadata={"ge": 0})
    #: injected in our transport (tests): fraction of outgoing messages dropped, added latency
    #: and uniform jitter (wall s), the RNG's seed (+ the vehicle number)
    drop: float = field(default=0.0, metadata={"ge": 0, "le": 1})
    latency: float = field(default=0.0, metadata={"ge": 0})
    jitter: float = field(default=0.0, metadata={"ge": 0})
    seed: int = field(default=0, metadata={"minimum": 0})


#: a read-only summary of some defaults under their old names (the values are the dataclasses')
DEFAULTS: dict[str, Any] = {
    "control_rate": default_of(ControlTable, "rate"),
    "physics_rate": default_of(SimulationTable, "physics_rate"),
    "check_rate": default_of(CheckSpec, "rate"),
    "check_a_max": default_of(CheckSpec, "a_max"),
    "telemetry_timeout": default_of(FlightSpec, "telemetry_timeout"),
    "heartbeat_timeout": default_of(FlightSpec, "heartbeat_timeout"),
    "setpoint_stream_before_offboard": default_of(FlightSpec, "stream_before_offboard"),
    "gcs_system_id": default_of(FlightSpec, "gcs_system_id"),
    "px4_base_port": default_of(FlightSpec, "base_port"),
    **{f"distributed_{k}": default_of(DistributedSpec, k)
       for k in ("prefix", "max_age", "loss_timeout", "wait", "start_margin")},
}


@dataclass(frozen=True)
class Mission:
    """A whole mission, validated. Built by :func:`load_mission` or :func:`parse_mission`."""

    name: str
    description: str
    duration: float
    origin: Geodetic
    vehicles: VehicleSet
    law: LawConfig
    obstacles: ObstacleField
    disturbance: DisturbanceSpec
    control_rate: float
    physics_rate: float
    delay_steps: int  # simulated transport delay: a command acts this many control ticks late
    check: CheckSpec
    flight: FlightSpec
    source: str = "<mission>"
    spray: Any = None  # gcs_ptpf.field.spray.SpraySpec: the field and sprayer ([spray]), or None
    distributed: DistributedSpec = field(default_factory=DistributedSpec)

    @property
    def reference(self) -> Reference:
        return self.law.reference

    def make_disturbance(self) -> Disturbance:
        return self.disturbance.build(self.vehicles.count)

    @property
    def control_substeps(self) -> int:
        """Physics steps per control step (the control rate divides the physics rate)."""
        return round(self.physics_rate / self.control_rate)

    def initial_errors(self, spawn: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """e1(0) = P(0) - q1(0) - delta (15), with q1(0) from the filters' initial mode."""
        P0 = self.vehicles.spawn if spawn is None else spawn
        q10 = self.reference.position(0.0) if self.law.filter_initial == "reference" else np.zeros(3)
        return P0 - q10 - self.law.delta

    def validate_initial_errors(self, spawn: NDArray[np.float64] | None = None) -> None:
        """|e1(0)| < rho1(0) per vehicle and axis (Theorem 2 needs it), else MissionError."""
        e = self.initial_errors(spawn)
        rho0 = self.law.position_envelope.rho0
        summary = initial_error_summary(e, rho0, [v.number for v in self.vehicles.specs])
        if summary:
            raise MissionError(
                f"{self.source}: envelope.position.rho0: the guarantee needs |e(0)| < rho0; {summary}")

    def with_changes(self, **changes: Any) -> Mission:
        from dataclasses import replace

        return replace(self, **changes)


TOP_LEVEL = frozenset({
    "mission", "reference", "vehicles", "formation", "vehicle", "topology", "filter", "envelope",
    "controller", "avoidance", "obstacles", "disturbance", "control", "simulation", "check", "flight",
    "spray", "distributed",
})


#: how many |e(0)| >= rho0 items an error names (the worst), before "and K more"
SHOWN_ERRORS = 5


def initial_error_summary(e: NDArray[np.float64], rho0: NDArray[np.float64], numbers: list[int],
                          digits: int = 3, shown: int = SHOWN_ERRORS) -> str:
    """The vehicle/axis pairs with |e1(0)| >= rho0, worst (largest |e1(0)| / rho0) first, at most
    ``shown`` of them then "and K more": one readable line at any N; "" when there are none."""
    bad = np.argwhere(np.abs(e) >= rho0)
    if not bad.size:
        return ""
    ratio = np.abs(e[bad[:, 0], bad[:, 1]]) / rho0[bad[:, 1]]
    order = np.argsort(-ratio, kind="stable")
    items = [f"vehicle {numbers[i]} axis {'XYZ'[p]}: |e1(0)| = {abs(e[i, p]):.{digits}f} m >= "
             f"rho0 = {rho0[p]:.{digits}f} m" for i, p in bad[order[:shown]]]
    if len(bad) > shown:
        items.append(f"and {len(bad) - shown} more vehicle/axis pairs")
    return "; ".join(items)


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission TOML file, or a shipped mission by name (``paper_flight``:
    gcs_ptpf/shipped.py; a file of that name in the working folder wins)."""
    from gcs_ptpf.shipped import names, resolve_mission

    p = resolve_mission(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        hint = ""
        if isinstance(exc, FileNotFoundError) and len(p.parts) == 1:
            hint = f" (nor a shipped mission: {', '.join(names())}; see gcs-ptpf missions)"
        raise MissionError(f"{p}: cannot read mission file: {exc.strerror or exc}{hint}") from exc
    except UnicodeDecodeError as exc:
        raise MissionError(f"{p}: not a mission file: a mission is UTF-8 TOML text, this file has "
                           f"a non-UTF-8 byte at offset {exc.start}") from exc
    if "\x00" in text:
        raise MissionError(f"{p}: not a mission file: a mission is UTF-8 TOML text, this file is "
                           f"binary (NUL bytes)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{p}: not valid TOML: {exc}") from exc
    return parse_mission(data, source=str(p))


def parse_mission(data: dict[str, Any], source: str = "<mission>") -> Mission:
    """Validate a parsed TOML document into a :class:`Mission`: one reader per table, called in
    this order (a table's default may depend on an earlier one: ``check.a_max`` on
    ``vehicles.a_max``), so a file with several mistakes always reports the same first one."""
    top = Section(data, "", source, known=TOP_LEVEL)
    unknown = sorted(set(data) - TOP_LEVEL)
    if unknown:
        raise MissionError(f"{source}: unknown section(s) {', '.join(map(repr, unknown))}; "
                           f"known: {', '.join(sorted(TOP_LEVEL))}")
    header = _mission_table(top.section("mission", required=True))
    reference = _reference(top.section("reference", required=True))
    vehicles, delta, gamma, feedforward = _vehicles(top, reference)
    graph = _topology(top.section("topology", required=True), vehicles.count)
    filt, filter_initial = _filter(top.section("filter"))
    env = top.section("envelope", required=True)
    pos_env = _envelope(env.section("position", required=True))
    vel_env = _envelope(env.section("velocity", required=True))
    env.finish()
    controller = _controller(top.section("controller", required=True), vehicles.plant, feedforward)
    obstacles = _obstacles(top)
    avoidance = _avoidance(top.section("avoidance"), vehicles, controller)
    disturbance = _disturbance(top.section("disturbance"), vehicles.count)
    control_rate = _control(top.section("control"))
    physics_rate, delay_steps = _simulation(top.section("simulation"), control_rate)
    check = _check(top.section("check"), vehicles.plant, controller, control_rate, delay_steps)
    flight = _flight(top.section("flight"), control_rate)
    distributed = _distributed(top.section("distributed"))
    spray = None
    if top.has("spray"):  # a field job: docs/field-jobs.md
        from gcs_ptpf.field.spray import parse_spray

        spray = parse_spray(top.section("spray"))

    top.finish()

    law = LawConfig(
        graph=graph,
        reference=reference,
        filter=filt,
        position_envelope=pos_env,
        velocity_envelope=vel_env,
        controller=controller,
        delta=delta,
        gamma=gamma,
        avoidance=avoidance,
        filter_initial=filter_initial,
    )
    mission = Mission(
        name=header.name,
        description=header.description,
        duration=header.duration,
        origin=header.origin,
        vehicles=vehicles,
        law=law,
        obstacles=obstacles,
        disturbance=disturbance,
        control_rate=control_rate,
        physics_rate=physics_rate,
        delay_steps=delay_steps,
        check=check,
        flight=flight,
        source=source,
        spray=spray,
        distributed=distributed,
    )
    mission.validate_initial_errors()
    return mission


# --- tables: one reader each, defaults from the tables' dataclasses (gcs_ptpf/mission_fields.py)


def _value_errors(sec: Section, build: Any, **kwargs: Any) -> Any:
    """``build(**kwargs)``, a ValueError of its checks (``FilterParams.__post_init__``) reported
    as the mission's error."""
    try:
        return build(**kwargs)
    except MissionError:
        raise
    except ValueError as exc:
        raise MissionError(f"{sec.source}: {exc}") from exc


def _mission_table(ms: Section) -> MissionTable:
    """``[mission]``."""
    values = read_fields(ms, MissionTable)
    origin = _geodetic(ms, "origin", default_of(MissionTable, "origin"))
    ms.finish()
    return MissionTable(**values, origin=origin)


def _vehicles(top: Section, reference: Reference) -> tuple[VehicleSet, NDArray[np.float64],
                                                           NDArray[np.float64], bool]:
    """``[vehicles]``, ``[formation]`` and ``[[vehicle]]``: the set, delta, gamma, feedforward."""
    vs = top.section("vehicles", required=True)
    count = read_key(vs, VehiclesTable, "count")
    plant = PlantParams(
        a_max=vs.number("a_max", default_of(PlantParams, "a_max"), gt=0, allow_inf=True),
        lag=vs.number("lag", default_of(PlantParams, "lag"), ge=0),
        ground=vs.boolean("ground", default_of(PlantParams, "ground")),
    )
    spawn, spawn_box = _spawn(vs, count)
    sysid_base = read_key(vs, VehiclesTable, "sysid_base")
    body_radius = read_key(vs, VehicleSet, "radius")
    separation = read_key(vs, VehicleSet, "separation", 2.0 * body_radius + SEPARATION_MARGIN_M)
    if separation < 2.0 * body_radius:
        raise vs.fail("separation", f"must be >= 2 radius = {2.0 * body_radius:g} m (the bodies "
                      f"touch below that), got {separation:g} m")
    airborne = read_key(vs, VehicleSet, "airborne_height",
                        default_of(VehicleSet, "airborne_height") if plant.ground else -math.inf)
    fleet_response = _response(vs.section("response"), None, plant) if vs.has("response") else None
    vehicle_params = _vehicle_params(vs.section("params"))
    vs.finish()

    fs = top.section("formation", required=True)
    delta = _per_vehicle(fs, "offsets", "offset_step", count, scale_by_number=True)
    gamma = _per_vehicle(fs, "velocity_offsets", "velocity_offset", count, scale_by_number=False)
    feedforward = read_key(fs, FormationTable, "feedforward")
    fs.finish()

    if spawn_box is not None and spawn_box[3] == "nearest":
        spawn = assign_slots(spawn, reference.position(0.0) + delta)
    specs = _vehicle_specs(top, count, spawn, delta, gamma, sysid_base, fleet_response, plant)
    responses = None
    if fleet_response is not None or any(v.response is not None for v in specs):
        base = fleet_response or ResponseModel("ideal").with_lag(plant.lag)
        responses = tuple(v.response or base for v in specs)
    vehicles = VehicleSet(specs, plant, spawn_box, radius=body_radius, separation=separation,
                          airborne_height=airborne, response=responses, params=vehicle_params)
    return vehicles, delta, gamma, feedforward


def _filter(flt: Section) -> tuple[FilterParams, str]:
    """``[filter]``: the filters' gains (13) and their initial state."""
    filt = _value_errors(flt, FilterParams, **read_fields(flt, FilterParams))
    initial = flt.string("initial", default_of(LawConfig, "filter_initial"), ("reference", "zero"))
    flt.finish()
    return filt, initial


def _controller(cs: Section, plant: PlantParams, feedforward: bool) -> ControllerParams:
    """``[controller]``: the gains of (18), (19) and the limits."""
    controller = ControllerParams(
        K1=cs.vector("K1", gt=0),
        K2=cs.vector("K2", gt=0),
        v_max=cs.number("v_max", default_of(ControllerParams, "v_max"), gt=0, allow_inf=True),
        a_max=cs.number("a_max", plant.a_max, gt=0, allow_inf=True),
        feedforward=feedforward,
    )
    cs.finish()
    return controller


def _avoidance(avs: Section, vehicles: VehicleSet,
               controller: ControllerParams) -> AvoidanceParams | None:
    """``[avoidance]``: AvoidanceParams's fields, or ``None`` when ``enabled = false``."""
    avoidance: AvoidanceParams | None = None
    if read_key(avs, AvoidanceTable, "enabled"):
        a_max = vehicles.plant.a_max
        a_brake = a_max if math.isfinite(a_max) else default_of(AvoidanceParams, "a_brake")
        cap = controller.a_max if math.isfinite(controller.a_max) else a_brake
        values = read_fields(avs, AvoidanceParams, defaults={"a_brake": a_brake, "vehicle_cap": cap})
        avoidance = _value_errors(avs, AvoidanceParams, **values, separation=vehicles.separation)
    else:  # the keys are allowed (and ignored): switching avoidance off is one line
        for f in table_fields(AvoidanceParams):
            avs.raw(field_key(f), None)
    avs.finish()
    return avoidance


def _control(ctl: Section) -> float:
    """``[control]``: the control rate (Hz), zero-order hold."""
    rate = read_fields(ctl, ControlTable)["rate"]
    ctl.finish()
    return float(rate)


def _simulation(sim: Section, control_rate: float) -> tuple[float, int]:
    """``[simulation]``: physics rate (a whole multiple of the control rate), transport delay."""
    fixed = default_of(SimulationTable, "physics_rate")
    values = read_fields(sim, SimulationTable, defaults={"physics_rate": max(fixed, control_rate)})
    sim.finish()
    physics_rate, delay_steps = values["physics_rate"], values["delay_steps"]
    ratio = physics_rate / control_rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise MissionError(
            f"{sim.source}: simulation.physics_rate: must be a whole multiple of control.rate "
            f"({control_rate} Hz), got {physics_rate} Hz"
        )
    return physics_rate, delay_steps


def _check(chk: Section, plant: PlantParams, controller: ControllerParams, control_rate: float,
           delay_steps: int) -> CheckSpec:
    """``[check]``: the platform ``gcs-ptpf check`` assumes (defaults: the mission's own)."""
    check = CheckSpec(**read_fields(chk, CheckSpec, defaults={
        "rate": control_rate if control_rate <= CHECK_RATE_MAX else default_of(CheckSpec, "rate"),
        "a_max": plant.a_max if math.isfinite(plant.a_max) else default_of(CheckSpec, "a_max"),
        "lag": plant.lag,
        "delay_steps": max(1, delay_steps),
        "v_max": controller.v_max,
    }))
    chk.finish()
    return check



def _geodetic(sec: Section, key: str, default: Geodetic | None) -> Geodetic:
    if not sec.has(key):
        sec.raw(key, None)
        if default is None:
            raise sec.fail(key, "is required")
        return default
    g = sec.section(key)
    lat = g.number("lat", ge=-90, le=90)
    lon = g.number("lon", ge=-180, le=180)
    alt = g.number("alt", default_of(Geodetic, "alt"))
    g.finish()
    return Geodetic(lat, lon, alt)


def _reference(sec: Section) -> Reference:
    kind = read_key(sec, ReferenceTable, "kind")
    if kind == "line":
        ref: Reference = LineReference.create(**read_fields(sec, LineTable))
    else:
        wp = sec.matrix("waypoints")
        if wp.shape[0] < 2:
            raise sec.fail("waypoints", "a path needs at least two waypoints")
        speed = sec.number("speed", gt=0)
        accel = sec.number("accel", gt=0)
        turn_radius = sec.number("turn_radius", default_of(PathReference, "turn_radius"), ge=0)
        start_speed = sec.number("start_speed", default_of(PathReference, "start_speed"), ge=0)
        start_time = sec.number("start_time", default_of(PathReference, "start_time"), ge=0)
        if start_speed > speed:
            raise sec.fail("start_speed", f"must be <= speed ({speed}), got {start_speed}")
        try:
            ref = PathReference(wp, speed=speed, accel=accel, turn_radius=turn_radius,
                                start_speed=start_speed, start_time=start_time)
        except ValueError as exc:  # geometry: legs, turns, length
            raise sec.fail("waypoints", str(exc)) from exc
    sec.finish()
    return ref


def _spawn(vs: Section, count: int) -> tuple[NDArray[np.float64],
                                            tuple[NDArray, NDArray, float, str] | None]:
    if vs.has("positions"):
        pos = vs.matrix("positions")
        if pos.shape[0] != count:
            raise vs.fail("positions", f"needs {count} rows (vehicles.count), got {pos.shape[0]}")
        vs.raw("spawn", None)
        return pos, None
    sp = vs.section("spawn", required=True)
    kind = read_key(sp, SpawnTable, "kind")
    if kind == "random":
        low = read_key(sp, RandomSpawn, "low")
        high = read_key(sp, RandomSpawn, "high")
        if np.any(high < low):
            raise sp.fail("high", "must be >= low on every axis")
        seed = read_key(sp, RandomSpawn, "seed")
        spacing = read_key(sp, RandomSpawn, "min_spacing")
        assign = read_key(sp, RandomSpawn, "assign")
        sp.finish()
        try:
            pos = random_spawn(low, high, count, seed, spacing)
        except ValueError as exc:
            raise sp.fail("min_spacing", str(exc)) from exc
        return pos, (low, high, spacing, assign)
    start = sp.vector("start")
    step = sp.vector("step")
    sp.finish()
    return start + np.arange(count)[:, None] * step, None


def random_spawn(low: NDArray, high: NDArray, count: int, seed: int,
                 min_spacing: float = 0.0) -> NDArray[np.float64]:
    """Uniform spawn positions in a box, reproducible from the seed.

    ``min_spacing > 0``: no two closer than that (each vehicle redrawn until it is; vehicles
    standing inside each other are not a start a law can be judged on). 0: the plain draw."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(low, high, size=(count, 3))
    if min_spacing <= 0:
        return pos
    for i in range(1, count):
        for _ in range(10_000):
            if np.all(np.linalg.norm(pos[:i] - pos[i], axis=1) >= min_spacing):
                break
            pos[i] = rng.uniform(low, high)
        else:
            raise ValueError(f"cannot place {count} vehicles {min_spacing:g} m apart in the box "
                             f"{np.asarray(low).tolist()} - {np.asarray(high).tolist()}")
    return pos


#: vehicles up to which :func:`assign_slots` searches every order instead of calling scipy
EXHAUSTIVE_ASSIGNMENT = 7


def assign_slots(spawn: NDArray[np.float64], slots: NDArray[np.float64]) -> NDArray[np.float64]:
    """The spawn positions reordered so that vehicle i starts at the one whose assignment to the
    slots minimises the summed squared distance (scipy's linear_sum_assignment): straight paths
    to the slots then do not swap places (no vehicle has to overtake another on its way)."""
    cost = ((slots[:, None, :] - spawn[None, :, :]) ** 2).sum(axis=2)
    n = cost.shape[0]
    if n <= EXHAUSTIVE_ASSIGNMENT:
        # Every order (7! = 5040 at most): the same optimum, without importing scipy.optimize,
        # which alone was a third of `simulate`'s start-up for the shipped six-vehicle missions.
        orders = np.array(list(itertools.permutations(range(n))), dtype=np.int64).reshape(-1, n)
        cols = orders[int(np.argmin(cost[np.arange(n), orders].sum(axis=1)))]
    else:
        from scipy.optimize import linear_sum_assignment

        _rows, cols = linear_sum_assignment(cost)
    return spawn[cols]


def _per_vehicle(sec: Section, list_key: str, step_key: str, count: int,
                 scale_by_number: bool) -> NDArray[np.float64]:
    """Offsets given as an explicit list, or as one vector (times the vehicle number, as the
    paper's ``delta_i = eta * i``, when ``scale_by_number``)."""
    if sec.has(list_key):
        m = sec.matrix(list_key)
        if m.shape[0] != count:
            raise sec.fail(list_key, f"needs {count} rows (vehicles.count), got {m.shape[0]}")
        sec.raw(step_key, None)
        return m
    v = sec.vector(step_key, default_of(FormationTable, step_key))
    if scale_by_number:
        return np.arange(1, count + 1)[:, None] * v
    return np.tile(v, (count, 1))


def _vehicle_params(sec: Section) -> dict[str, dict[str, float]]:
    """``[vehicles.params.px4]`` / ``[vehicles.params.ardupilot]``: NAME = number (gcs_ptpf.live.params)."""
    out: dict[str, dict[str, float]] = {}
    for ap in autopilot_names():  # the registered autopilots (gcs_ptpf.autopilots)
        if not sec.has(ap):
            continue
        t = sec.section(ap)
        vals = {}
        for name in list(t.data):
            if not (isinstance(name, str) and 0 < len(name) <= 16 and name.isascii()
                    and name.replace("_", "").isalnum()):
                raise t.fail(name, "a MAVLink parameter name is 1-16 ASCII letters, digits or '_'")
            vals[name] = t.number(name, allow_inf=False)
        t.finish()
        out[ap] = vals
    sec.finish()
    return out


def _response(sec: Section, base: ResponseModel | None, plant: PlantParams) -> ResponseModel:
    """``[vehicles.response]`` (or a vehicle's ``response``): a profile, then field overrides."""
    if base is None or sec.has("profile"):
        name = sec.string("profile", "ideal", ("ideal", "px4", "ardupilot"))
        base = response_profile(name) if name != "ideal" else ResponseModel("ideal").with_lag(plant.lag)
    values: dict[str, Any] = {}
    for key in ("dead_time_s", "lag_s", "drag_per_s"):
        if sec.has(key):
            values[key] = sec.vector(key, ge=0)
    if sec.has("jerk_max"):
        values["jerk_max"] = sec.number("jerk_max", gt=0, allow_inf=True)
    if sec.has("tilt_max_deg"):
        values["tilt_max_deg"] = sec.number("tilt_max_deg", gt=0, le=90)
    if sec.has("spool_up_s"):
        values["spool_up_s"] = sec.number("spool_up_s", ge=0)
    if sec.has("onboard"):
        ob = sec.section("onboard")
        values["onboard"] = {k: ob.vector(k, ge=0) for k in ("pos_p", "vel_p", "vel_i") if ob.has(k)}
        ob.finish()
    sec.finish()
    try:
        return response_override(base, values)
    except ValueError as exc:
        raise MissionError(f"{sec.source}: {sec.path}: {exc}") from exc


def _vehicle_specs(top: Section, count: int, spawn: NDArray, delta: NDArray, gamma: NDArray,
                   sysid_base: int, fleet_response: ResponseModel | None = None,
                   plant: PlantParams | None = None) -> tuple[VehicleSpec, ...]:
    overrides: dict[int, Section] = {}
    for entry in top.sections("vehicle"):
        num = entry.integer("number", minimum=1, maximum=count)
        if num in overrides:
            raise entry.fail("number", f"vehicle {num} is configured twice")
        overrides[num] = entry
    specs = []
    for i in range(count):
        num = i + 1
        s = overrides.get(num)
        sysid = default_sysid(sysid_base, i)
        endpoint = None
        autopilot = default_of(VehicleSpec, "autopilot")
        local_origin = None
        local_offset = None
        own_response = None
        sp, dl, gm = spawn[i], delta[i], gamma[i]
        if s is not None:
            if s.has("response"):
                own_response = _response(s.section("response"), fleet_response, plant or PlantParams())
            sysid = s.integer("sysid", sysid, minimum=1, maximum=255)
            endpoint = s.string("endpoint", None) if s.has("endpoint") else None
            autopilot = s.string("autopilot", autopilot, ("auto", *autopilot_names()))
            if s.has("spawn"):
                sp = s.vector("spawn")
            if s.has("offset"):
                dl = s.vector("offset")
            if s.has("velocity_offset"):
                gm = s.vector("velocity_offset")
            if s.has("local_origin"):
                local_origin = _geodetic(s, "local_origin", None)
            if s.has("local_offset"):
                local_offset = s.vector("local_offset")
            if local_origin is not None and local_offset is not None:
                raise s.fail("local_offset", "give local_origin or local_offset, not both")
            s.finish()
        specs.append(VehicleSpec(num, sysid, np.array(sp), np.array(dl), np.array(gm), endpoint,
                                 autopilot, local_origin, local_offset, own_response))
    # ids need only be unique per link (one vehicle per link unless two share an endpoint):
    # past 255 vehicles they repeat (docs/missions.md, "More than 255 vehicles")
    links = [v.endpoint for v in specs]
    repeated = repeated_on_a_link([v.sysid for v in specs], links)
    if repeated:
        link, sysid, idx = repeated[0]
        raise MissionError(f"{top.source}: vehicle: vehicles {', '.join(str(i + 1) for i in idx)} share "
                           f"endpoint {link!r} and system id {sysid}: ids must be unique per link")
    return tuple(specs)


def _topology(sec: Section, count: int) -> Graph:
    kind = read_key(sec, TopologyTable, "kind")
    try:
        if kind == "chain":
            graph = Graph.chain(count)
            if sec.has("edges"):
                raise sec.fail("edges", 'kind = "chain" builds the edges itself (2 <- 1, 3 <- 2, '
                               '...): give edges with kind = "edges" (the default), or remove them')
            if sec.raw("pinned", [1]) != [1]:
                raise sec.fail("pinned", 'kind = "chain" pins vehicle 1 only (pinned = [1]): give '
                               'other pinned vehicles with kind = "edges", or remove pinned')
        else:
            pinned = sec.raw("pinned")
            if not isinstance(pinned, list) or not all(isinstance(p, int) for p in pinned):
                raise sec.fail("pinned", f"must be a list of vehicle numbers, got {pinned!r}")
            if kind == "complete":
                edges = [[i, j] for i in range(1, count + 1) for j in range(1, count + 1) if i != j]
                if sec.has("edges"):
                    raise sec.fail("edges", 'kind = "complete" links every pair itself: give edges '
                                   'with kind = "edges" (the default), or remove them')
            else:
                edges = sec.raw("edges", default_of(TopologyTable, "edges"))
                if not isinstance(edges, list):
                    raise sec.fail("edges", "must be a list of [receiver, sender(, weight)]")
            graph = Graph.from_edges(count, edges, pinned)
        graph.validate()
    except TopologyError as exc:
        raise MissionError(f"{sec.source}: {sec.path}: {exc}") from exc
    sec.finish()
    return graph


def _envelope(sec: Section) -> Envelope:
    rho0 = read_key(sec, EnvelopeTable, "rho0")
    rho_inf = read_key(sec, EnvelopeTable, "rho_inf")
    l = read_key(sec, EnvelopeTable, "l")
    T = read_key(sec, EnvelopeTable, "settling_time", None) if sec.has("settling_time") else None
    sec.finish()
    if np.any(rho0 <= rho_inf):
        raise sec.fail("rho0", f"must exceed rho_inf on every axis: {rho0.tolist()} vs {rho_inf.tolist()}")
    try:
        return Envelope.create(rho0, rho_inf, l, T)
    except ValueError as exc:  # the settling time (rho0 - rho_inf)^(1 + l) overflows
        raise sec.fail("l" if T is None else "settling_time", str(exc)) from exc


def _obstacles(top: Section) -> ObstacleField:
    secs = top.sections("obstacles")
    if not secs:
        return ObstacleField.empty()
    pos, vel, rad, hgt, kinds = [], [], [], [], []
    for s in secs:
        # kind = "sphere" (a bird: centre position, constant velocity) or "cylinder" (a tree,
        # pole or mast standing on the ground: centre [x, y], height, base z): docs/obstacles.md
        kind = read_key(s, ObstacleTable, "kind")
        if kind == "cylinder":
            c = s.vector("centre", length=2, allow_scalar=False)
            pos.append(np.array([c[0], c[1], s.number("base", default_of(ObstacleTable, "base"))]))
            vel.append(np.zeros(3))
            hgt.append(s.number("height", gt=0))
        else:
            pos.append(s.vector("position", allow_scalar=False))
            vel.append(read_key(s, ObstacleTable, "velocity"))
            hgt.append(0.0)
        kinds.append(KINDS.index(kind))
        rad.append(read_key(s, ObstacleTable, "radius"))
        read_key(s, ObstacleTable, "name")
        s.finish()
    return as_obstacle_field(pos, vel, rad, hgt, kinds)


def _disturbance(sec: Section, count: int) -> DisturbanceSpec:
    kind = read_key(sec, DisturbanceSpec, "kind")
    params: dict[str, Any] = {}
    if kind == "paper":
        params["scale"] = sec.number("scale", default_of(PaperDisturbance, "scale"), ge=0)
    elif kind == "gusts":
        gust = GustDisturbance
        params["amplitude"] = sec.vector("amplitude", default_of(gust, "amplitude"), ge=0)
        params["seed"] = sec.integer("seed", default_of(gust, "seed"), minimum=0)
        params["modes"] = sec.integer("modes", default_of(gust, "modes"), minimum=1, maximum=64)
        params["f_min"] = sec.number("f_min", default_of(gust, "f_min"), gt=0)
        params["f_max"] = sec.number("f_max", default_of(gust, "f_max"), gt=0)
        if params["f_max"] < params["f_min"]:
            raise sec.fail("f_max", "must be >= f_min")
    sec.finish()
    spec = DisturbanceSpec(kind, params)
    spec.build(count)  # validate now, not at take-off
    return spec


def _distributed(sec: Section) -> DistributedSpec:
    spec = DistributedSpec(**read_fields(sec, DistributedSpec))
    sec.finish()
    if not spec.prefix or any(c in spec.prefix for c in "*$?#"):
        raise sec.fail("prefix", "must be a non-empty zenoh key without wildcards")
    return spec


def _flight(sec: Section, control_rate: float) -> FlightSpec:
    gf = sec.section("geofence")
    gmin = gf.vector("min", default_of(FlightSpec, "geofence_min"), allow_inf=True)
    gmax = gf.vector("max", default_of(FlightSpec, "geofence_max"), allow_inf=True)
    gf.finish()
    if np.any(gmax <= gmin):
        raise sec.fail("geofence", "max must exceed min on every axis")
    rate = control_rate if control_rate <= FLIGHT_RATE_MAX else default_of(FlightSpec, "rate")
    spec = FlightSpec(**read_fields(sec, FlightSpec, defaults={
        "rate": rate,
        "base_port": lambda got: (ARDUPILOT_SITL_BASE_PORT if got["endpoints"] == "ardupilot-sitl"
                                  else default_of(FlightSpec, "base_port")),
    }), geofence_min=gmin, geofence_max=gmax)
    sec.finish()
    return spec
