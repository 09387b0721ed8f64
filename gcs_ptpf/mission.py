"""Missions: a TOML file validated into one typed, immutable :class:`Mission`.

The defaults live here and only here (the dataclass defaults of the core parameter classes and
the ``DEFAULTS`` below). ``docs/missions.md`` documents every field; ``mission_configs/``
holds worked examples, starting with the paper's study. Errors name the field
(``section.key``) and the reason. The check ``|e(0)| < rho0`` is done here, per vehicle and
axis, because the paper's guarantee needs it (Theorem 2).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.config_reader import Section
from gcs_ptpf.core.avoidance import AvoidanceParams, as_obstacle_arrays
from gcs_ptpf.core.controller import ControllerParams
from gcs_ptpf.core.envelope import Envelope
from gcs_ptpf.core.filters import FilterParams
from gcs_ptpf.core.law import LawConfig, ObstacleField
from gcs_ptpf.core.reference import LineReference, PathReference, Reference
from gcs_ptpf.core.topology import Graph, TopologyError
from gcs_ptpf.disturbance import Disturbance, make_disturbance
from gcs_ptpf.errors import MissionError
from gcs_ptpf.frames import Geodetic
from gcs_ptpf.plant import PlantParams
from gcs_ptpf.response import SETPOINT_MODES, ResponseModel
from gcs_ptpf.response import override as response_override
from gcs_ptpf.response import profile as response_profile

#: PX4 SITL's default home (Zurich), also our default mission origin.
DEFAULT_ORIGIN = Geodetic(47.397742, 8.545594, 488.0)

DEFAULTS: dict[str, Any] = {
    "control_rate": 50.0,  # Hz
    "physics_rate": 1000.0,  # Hz
    "check_rate": 50.0,  # Hz: the flight rate a design check assumes when the mission is finer
    "check_a_max": 10.0,  # m/s^2: ~ what a multirotor gives; the paper's a_max
    "telemetry_timeout": 0.5,  # s
    "heartbeat_timeout": 10.0,  # s
    "setpoint_stream_before_offboard": 1.2,  # s (PX4 docs: > 1 s at > 2 Hz)
    "gcs_system_id": 255,
    "px4_base_port": 14540,
}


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

    specs: tuple[VehicleSpec, ...]
    plant: PlantParams
    #: random spawn: (low, high, min_spacing, assign)
    spawn_box: tuple[NDArray[np.float64], NDArray[np.float64], float, str] | None = None
    radius: float = 0.5  # m: body radius (a sphere around the centre); docs/missions.md
    separation: float = 1.5  # m: minimum centre distance wanted between two vehicles
    airborne_height: float = 0.5  # m: a pair is judged once both are at or above this Z
    #: per vehicle, from ``[vehicles.response]`` (``None``: the legacy plant, ``a_max`` + ``lag``)
    response: tuple[ResponseModel, ...] | None = None
    #: ``[vehicles.params]``: autopilot ("px4", "ardupilot") -> parameter name -> value
    params: dict[str, dict[str, float]] = field(default_factory=dict)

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
    kind: str = "none"
    params: dict[str, Any] = field(default_factory=dict)

    def build(self, count: int, indices: NDArray[np.float64] | None = None) -> Disturbance:
        params = dict(self.params)
        if self.kind == "paper" and indices is not None:
            params["indices"] = indices
        return make_disturbance(self.kind, count, **params)


@dataclass(frozen=True)
class CheckSpec:
    """What the pre-flight design check assumes about the flight platform."""

    rate: float
    a_max: float
    lag: float
    delay_steps: int = 1
    v_max: float = math.inf


@dataclass(frozen=True)
class FlightSpec:
    """Live-loop settings (``gcs-ptpf run``)."""

    rate: float
    telemetry_timeout: float = DEFAULTS["telemetry_timeout"]
    heartbeat_timeout: float = DEFAULTS["heartbeat_timeout"]
    stream_before_offboard: float = DEFAULTS["setpoint_stream_before_offboard"]
    gcs_system_id: int = DEFAULTS["gcs_system_id"]
    takeoff: str = "mission"  # "mission": the law lifts off from the ground; "autopilot"
    takeoff_height: float = 2.5
    end_action: str = "hold"  # "hold" or "land"
    geofence_min: NDArray[np.float64] = field(default_factory=lambda: np.full(3, -math.inf))
    geofence_max: NDArray[np.float64] = field(default_factory=lambda: np.full(3, math.inf))
    widen_rho0: bool = False
    adsb_obstacles: bool = False
    adsb_radius: float = 5.0
    adsb_timeout: float = 3.0  # s: an aircraft not heard of for this long is dropped
    ready_timeout: float = 60.0  # s (wall) for every vehicle's position and EKF origin
    hold: str = "position"  # ArduPilot hold: "position" (GUIDED at the spot) or "loiter"
    max_stall: float = 1.0  # s: the longest offboard-loss timeout a vehicle may have
    signing_key: str = ""  # file with a 32-byte MAVLink 2 signing key (hex or base64)
    endpoints: str = "px4-sitl"  # "px4-sitl", "ardupilot-sitl" or "explicit"
    base_port: int = DEFAULTS["px4_base_port"]
    host: str = "127.0.0.1"
    #: what is sent (gcs_ptpf.core.setpoint): "accel", "velocity+accel", "position+velocity+accel"
    setpoint: str = "accel"
    predict: bool = False  # act on the state predicted over the response's dead time + lag
    leash_m: float = 1.0  # reference modes: |p_r - P| <= leash_m per axis
    leash_m_s: float = 1.5  # |v_r - Q| <= leash_m_s per axis
    jerk_max: float = math.inf  # m/s^3: |du/dt| of the command sent (norm)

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
    "spray",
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
    """Validate a parsed TOML document into a :class:`Mission`."""
    top = Section(data, "", source, known=TOP_LEVEL)
    unknown = sorted(set(data) - TOP_LEVEL)
    if unknown:
        raise MissionError(f"{source}: unknown section(s) {', '.join(map(repr, unknown))}; "
                           f"known: {', '.join(sorted(TOP_LEVEL))}")
    ms = top.section("mission", required=True)
    name = ms.string("name")
    description = ms.string("description", "")
    duration = ms.number("duration", gt=0)
    origin = _geodetic(ms, "origin", DEFAULT_ORIGIN)
    ms.finish()

    reference = _reference(top.section("reference", required=True))

    vs = top.section("vehicles", required=True)
    count = vs.integer("count", minimum=1, maximum=100_000)
    plant = PlantParams(
        a_max=vs.number("a_max", math.inf, gt=0, allow_inf=True),
        lag=vs.number("lag", 0.0, ge=0),
        ground=vs.boolean("ground", False),
    )
    spawn, spawn_box = _spawn(vs, count)
    sysid_base = vs.integer("sysid_base", 1, minimum=1, maximum=255)
    body_radius = vs.number("radius", 0.5, gt=0)
    separation = vs.number("separation", 2.0 * body_radius + 0.5, gt=0)
    if separation < 2.0 * body_radius:
        raise vs.fail("separation", f"must be >= 2 radius = {2.0 * body_radius:g} m (the bodies "
                      f"touch below that), got {separation:g} m")
    airborne = vs.number("airborne_height", 0.5 if plant.ground else -math.inf, allow_inf=True)
    fleet_response = _response(vs.section("response"), None, plant) if vs.has("response") else None
    vehicle_params = _vehicle_params(vs.section("params"))
    vs.finish()

    fs = top.section("formation", required=True)
    delta = _per_vehicle(fs, "offsets", "offset_step", count, scale_by_number=True)
    gamma = _per_vehicle(fs, "velocity_offsets", "velocity_offset", count, scale_by_number=False)
    feedforward = fs.boolean("feedforward", False)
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

    graph = _topology(top.section("topology", required=True), count)

    flt = top.section("filter")
    try:
        filt = FilterParams(
            c0=flt.number("c0", 2.0, gt=0),
            c1=flt.number("c1", 6.0, gt=0),
            c2=flt.number("c2", 12.0, gt=0),
            switch=flt.string("switch", "tanh", ("tanh", "sign")),
            width=flt.number("width", 0.01, gt=0),
            estimator_gain=flt.number("estimator_gain", 1.0, gt=0),
            max_substep=flt.number("max_substep", 0.02, gt=0),
        )
    except MissionError:
        raise
    except ValueError as exc:
        raise MissionError(f"{source}: {exc}") from exc
    filter_initial = flt.string("initial", "reference", ("reference", "zero"))
    flt.finish()

    env = top.section("envelope", required=True)
    pos_env = _envelope(env.section("position", required=True))
    vel_env = _envelope(env.section("velocity", required=True))
    env.finish()

    cs = top.section("controller", required=True)
    controller = ControllerParams(
        K1=cs.vector("K1", gt=0),
        K2=cs.vector("K2", gt=0),
        v_max=cs.number("v_max", math.inf, gt=0, allow_inf=True),
        a_max=cs.number("a_max", plant.a_max, gt=0, allow_inf=True),
        feedforward=feedforward,
    )
    cs.finish()

    obstacles = _obstacles(top)
    avs = top.section("avoidance")
    avoidance: AvoidanceParams | None = None
    if avs.boolean("enabled", True):
        a_brake_default = plant.a_max if math.isfinite(plant.a_max) else DEFAULTS["check_a_max"]
        try:
            avoidance = AvoidanceParams(
                K3=avs.vector("K3", 15.0, gt=0),
                dis_saf=avs.number("dis_saf", 1.0, gt=0),
                horizon=avs.number("horizon", 5.0, ge=0),
                a_brake=avs.number("a_brake", a_brake_default, gt=0),
                min_clearance=avs.number("min_clearance", 0.1, gt=0),
                form=avs.string("form", "bounded", ("bounded", "printed-experimental")),
                sigma_epsilon=avs.number("sigma_epsilon", 0.05, gt=0),
                **_vehicle_avoidance(avs, separation, controller.a_max, a_brake_default),
            )
        except MissionError:
            raise
        except ValueError as exc:
            raise MissionError(f"{source}: {exc}") from exc
    else:
        for key in ("K3", "dis_saf", "horizon", "a_brake", "min_clearance", "form", "sigma_epsilon",
                    "vehicles", "vehicle_margin", "vehicle_cap", "vehicle_lateral"):
            avs.raw(key, None)
    avs.finish()

    disturbance = _disturbance(top.section("disturbance"), count)

    ctl = top.section("control")
    control_rate = ctl.number("rate", DEFAULTS["control_rate"], gt=0)
    ctl.string("hold", "zoh", ("zoh",))
    ctl.finish()
    sim = top.section("simulation")
    physics_rate = sim.number("physics_rate", max(DEFAULTS["physics_rate"], control_rate), gt=0)
    delay_steps = sim.integer("delay_steps", 0, minimum=0, maximum=10)
    sim.finish()
    ratio = physics_rate / control_rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise MissionError(
            f"{source}: simulation.physics_rate: must be a whole multiple of control.rate "
            f"({control_rate} Hz), got {physics_rate} Hz"
        )

    chk = top.section("check")
    check = CheckSpec(
        rate=chk.number("rate", control_rate if control_rate <= 200 else DEFAULTS["check_rate"], gt=0),
        a_max=chk.number(
            "a_max", plant.a_max if math.isfinite(plant.a_max) else DEFAULTS["check_a_max"], gt=0
        ),
        lag=chk.number("lag", plant.lag, ge=0),
        delay_steps=chk.integer("delay_steps", max(1, delay_steps), minimum=0, maximum=10),
        v_max=chk.number("v_max", controller.v_max, gt=0, allow_inf=True),
    )
    chk.finish()

    flight = _flight(top.section("flight"), control_rate)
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
        name=name,
        description=description,
        duration=duration,
        origin=origin,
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
    )
    mission.validate_initial_errors()
    return mission


# --- sections ---------------------------------------------------------------------------------


def _vehicle_avoidance(avs: Section, separation: float, a_max: float,
                       a_brake: float) -> dict[str, Any]:
    """``[avoidance] vehicles, vehicle_margin, vehicle_cap, vehicle_lateral`` (docs/separation.md)."""
    on = avs.boolean("vehicles", True)
    margin = avs.number("vehicle_margin", 1.5, gt=0)  # > min_clearance: AvoidanceParams checks
    cap = avs.number("vehicle_cap", a_max if math.isfinite(a_max) else a_brake, gt=0)
    lateral = avs.number("vehicle_lateral", 0.5, ge=0)
    return {"vehicles": on, "separation": separation, "vehicle_margin": margin,
            "vehicle_cap": cap, "vehicle_lateral": lateral}


def _geodetic(sec: Section, key: str, default: Geodetic | None) -> Geodetic:
    if not sec.has(key):
        sec.raw(key, None)
        if default is None:
            raise sec.fail(key, "is required")
        return default
    g = sec.section(key)
    lat = g.number("lat", ge=-90, le=90)
    lon = g.number("lon", ge=-180, le=180)
    alt = g.number("alt", 0.0)
    g.finish()
    return Geodetic(lat, lon, alt)


def _reference(sec: Section) -> Reference:
    kind = sec.string("kind", choices=("line", "path"))
    if kind == "line":
        ref: Reference = LineReference.create(sec.vector("start"), sec.vector("velocity"))
    else:
        wp = sec.matrix("waypoints")
        if wp.shape[0] < 2:
            raise sec.fail("waypoints", "a path needs at least two waypoints")
        speed = sec.number("speed", gt=0)
        accel = sec.number("accel", gt=0)
        turn_radius = sec.number("turn_radius", 0.0, ge=0)
        start_speed = sec.number("start_speed", 0.0, ge=0)
        start_time = sec.number("start_time", 0.0, ge=0)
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
    kind = sp.string("kind", "random", ("random", "line"))
    if kind == "random":
        low = sp.vector("low")
        high = sp.vector("high")
        if np.any(high < low):
            raise sp.fail("high", "must be >= low on every axis")
        seed = sp.integer("seed", 0, minimum=0)
        spacing = sp.number("min_spacing", 0.0, ge=0)
        assign = sp.string("assign", "index", ("index", "nearest"))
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


def assign_slots(spawn: NDArray[np.float64], slots: NDArray[np.float64]) -> NDArray[np.float64]:
    """The spawn positions reordered so that vehicle i starts at the one whose assignment to the
    slots minimises the summed squared distance (scipy's linear_sum_assignment): straight paths
    to the slots then do not swap places (no vehicle has to overtake another on its way)."""
    from scipy.optimize import linear_sum_assignment

    cost = ((slots[:, None, :] - spawn[None, :, :]) ** 2).sum(axis=2)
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
    v = sec.vector(step_key, [0.0, 0.0, 0.0])
    if scale_by_number:
        return np.arange(1, count + 1)[:, None] * v
    return np.tile(v, (count, 1))


def _vehicle_params(sec: Section) -> dict[str, dict[str, float]]:
    """``[vehicles.params.px4]`` / ``[vehicles.params.ardupilot]``: NAME = number (gcs_ptpf.live.params)."""
    out: dict[str, dict[str, float]] = {}
    for ap in ("px4", "ardupilot"):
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
    for s in top.sections("vehicle"):
        num = s.integer("number", minimum=1, maximum=count)
        if num in overrides:
            raise s.fail("number", f"vehicle {num} is configured twice")
        overrides[num] = s
    specs = []
    for i in range(count):
        num = i + 1
        s = overrides.get(num)
        sysid = sysid_base + i
        endpoint = None
        autopilot = "auto"
        local_origin = None
        local_offset = None
        own_response = None
        sp, dl, gm = spawn[i], delta[i], gamma[i]
        if s is not None:
            if s.has("response"):
                own_response = _response(s.section("response"), fleet_response, plant or PlantParams())
            sysid = s.integer("sysid", sysid, minimum=1, maximum=255)
            endpoint = s.string("endpoint", None) if s.has("endpoint") else None
            autopilot = s.string("autopilot", "auto", ("auto", "px4", "ardupilot"))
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
        # a system id past 255 (sysid_base + i for big swarms) is fine offline (simulate, check,
        # tune never put it on the wire); gcs-ptpf run refuses it (live/command.py resolve_endpoints)
        specs.append(VehicleSpec(num, sysid, np.array(sp), np.array(dl), np.array(gm), endpoint,
                                 autopilot, local_origin, local_offset, own_response))
    ids = [v.sysid for v in specs]
    if len(set(ids)) != len(ids):
        dup = sorted({x for x in ids if ids.count(x) > 1})
        raise MissionError(f"{top.source}: vehicle: system ids must be unique, repeated: {dup}")
    return tuple(specs)


def _topology(sec: Section, count: int) -> Graph:
    kind = sec.string("kind", "edges", ("edges", "chain", "complete"))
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
                edges = sec.raw("edges", [])
                if not isinstance(edges, list):
                    raise sec.fail("edges", "must be a list of [receiver, sender(, weight)]")
            graph = Graph.from_edges(count, edges, pinned)
        graph.validate()
    except TopologyError as exc:
        raise MissionError(f"{sec.source}: {sec.path}: {exc}") from exc
    sec.finish()
    return graph


def _envelope(sec: Section) -> Envelope:
    rho0 = sec.vector("rho0", gt=0)
    rho_inf = sec.vector("rho_inf", gt=0)
    l = sec.vector("l", gt=0)
    T = sec.vector("settling_time", gt=0) if sec.has("settling_time") else None
    sec.finish()
    if np.any(rho0 <= rho_inf):
        raise sec.fail("rho0", f"must exceed rho_inf on every axis: {rho0.tolist()} vs {rho_inf.tolist()}")
    return Envelope.create(rho0, rho_inf, l, T)


def _obstacles(top: Section) -> ObstacleField:
    secs = top.sections("obstacles")
    if not secs:
        return ObstacleField.empty()
    pos, vel, rad = [], [], []
    for s in secs:
        pos.append(s.vector("position", allow_scalar=False))
        vel.append(s.vector("velocity", [0.0, 0.0, 0.0], allow_scalar=False))
        rad.append(s.number("radius", gt=0))
        s.string("name", "")
        s.finish()
    p, v, r = as_obstacle_arrays(pos, vel, rad)
    return ObstacleField(p, v, r)


def _disturbance(sec: Section, count: int) -> DisturbanceSpec:
    kind = sec.string("kind", "none", ("none", "paper", "gusts"))
    params: dict[str, Any] = {}
    if kind == "paper":
        params["scale"] = sec.number("scale", 1.0, ge=0)
    elif kind == "gusts":
        params["amplitude"] = sec.vector("amplitude", 1.0, ge=0)
        params["seed"] = sec.integer("seed", 0, minimum=0)
        params["modes"] = sec.integer("modes", 4, minimum=1, maximum=64)
        params["f_min"] = sec.number("f_min", 0.05, gt=0)
        params["f_max"] = sec.number("f_max", 2.0, gt=0)
        if params["f_max"] < params["f_min"]:
            raise sec.fail("f_max", "must be >= f_min")
    sec.finish()
    spec = DisturbanceSpec(kind, params)
    spec.build(count)  # validate now, not at take-off
    return spec


def _flight(sec: Section, control_rate: float) -> FlightSpec:
    gf = sec.section("geofence")
    gmin = gf.vector("min", [-math.inf] * 3, allow_inf=True)
    gmax = gf.vector("max", [math.inf] * 3, allow_inf=True)
    gf.finish()
    if np.any(gmax <= gmin):
        raise sec.fail("geofence", "max must exceed min on every axis")
    spec = FlightSpec(
        rate=sec.number(
            "rate", control_rate if control_rate <= 400 else DEFAULTS["control_rate"], gt=0, le=400
        ),
        telemetry_timeout=sec.number("telemetry_timeout", DEFAULTS["telemetry_timeout"], gt=0),
        heartbeat_timeout=sec.number("heartbeat_timeout", DEFAULTS["heartbeat_timeout"], gt=0),
        stream_before_offboard=sec.number(
            "stream_before_offboard", DEFAULTS["setpoint_stream_before_offboard"], ge=1.0
        ),
        gcs_system_id=sec.integer("gcs_system_id", DEFAULTS["gcs_system_id"], minimum=1, maximum=255),
        takeoff=sec.string("takeoff", "mission", ("mission", "autopilot")),
        takeoff_height=sec.number("takeoff_height", 2.5, gt=0),
        end_action=sec.string("end_action", "hold", ("hold", "land")),
        geofence_min=gmin,
        geofence_max=gmax,
        widen_rho0=sec.boolean("widen_rho0", False),
        adsb_obstacles=sec.boolean("adsb_obstacles", False),
        adsb_radius=sec.number("adsb_radius", 5.0, gt=0),
        adsb_timeout=sec.number("adsb_timeout", 3.0, gt=0),
        ready_timeout=sec.number("ready_timeout", 60.0, gt=0),
        hold=sec.string("hold", "position", ("position", "loiter")),
        max_stall=sec.number("max_stall", 1.0, gt=0, allow_inf=True),
        signing_key=sec.string("signing_key", ""),
        endpoints=(scheme := sec.string("endpoints", "px4-sitl", ("px4-sitl", "ardupilot-sitl", "explicit"))),
        base_port=sec.integer("base_port", 5760 if scheme == "ardupilot-sitl" else DEFAULTS["px4_base_port"],
                              minimum=1, maximum=65535),
        host=sec.string("host", "127.0.0.1"),
        setpoint=sec.string("setpoint", "accel", SETPOINT_MODES),
        predict=sec.boolean("predict", False),
        leash_m=sec.number("leash_m", 1.0, gt=0, allow_inf=True),
        leash_m_s=sec.number("leash_m_s", 1.5, gt=0, allow_inf=True),
        jerk_max=sec.number("jerk_max", math.inf, gt=0, allow_inf=True),
    )
    sec.finish()
    return spec
