"""The whole control law in one step: filters (12)-(14'), controller (15)-(19), avoidance.

:class:`FormationLaw` is what every driver calls (the offline simulator, the live MAVLink loop,
the log replay): given mission time and the vehicles' mission-frame states it returns each
vehicle's saturated acceleration command and every intermediate term. :class:`AgentLaw` is
the same law for one agent that knows only its own state, its in-neighbours' filter messages
and (for vehicle-vehicle avoidance, docs/separation.md) the other vehicles' states it receives,
for the distributed mode; both compute the same numbers (tests/core/test_core_filters.py,
tests/core/test_core_separation.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_ptpf.core.avoidance import (
    AvoidanceParams,
    avoidance_constants,
    printed_avoidance_kernel,
    repulsion_kernel,
    vehicle_constants,
)
from gcs_ptpf.core.controller import (
    ControllerParams,
    ControlTerms,
    control_kernel,
    saturate_kernel,
)
from gcs_ptpf.core.envelope import Envelope
from gcs_ptpf.core.filters import (
    FilterMessage,
    FilterParams,
    FilterState,
    advance_agent,
    filter_constants,
    filter_substeps,
    neighbour_sums,
    reference_table,
    substep_count,
)
from gcs_ptpf.core.jit import choose, compiled, kernel
from gcs_ptpf.core.obstacles import NO_OBSTACLES, ObstacleArrays, Obstacles
from gcs_ptpf.core.obstacles import ObstacleField as ObstacleField  # re-exported for the drivers
from gcs_ptpf.core.reference import Reference
from gcs_ptpf.core.repair import GraphRepair
from gcs_ptpf.core.separation import vehicle_repulsion_kernel
from gcs_ptpf.core.topology import Graph, TopologyError


@dataclass(frozen=True)
class StateMessage:
    """One vehicle's mission-frame position and velocity (3,) each: what the per-agent law needs
    of the other vehicles for vehicle-vehicle avoidance (the vectorised law has them all)."""

    position: NDArray[np.float64]
    velocity: NDArray[np.float64]


@dataclass(frozen=True)
class LawConfig:
    """Everything the law needs, already validated (built from a mission file)."""

    graph: Graph
    reference: Reference
    filter: FilterParams
    position_envelope: Envelope
    velocity_envelope: Envelope
    controller: ControllerParams
    delta: NDArray[np.float64]  # (N, 3) formation offsets
    gamma: NDArray[np.float64]  # (N, 3) velocity offsets
    avoidance: AvoidanceParams | None = None
    filter_initial: str = "reference"
    #: (N,) group of each vehicle (vehicles of different groups never see each other: the Monte
    #: Carlo batch's independent copies); None: one group
    groups: NDArray[np.int64] | None = None

    @property
    def count(self) -> int:
        return self.graph.count


@dataclass
class LawOutput:
    """One step's command and the terms behind it."""

    t: float
    u: NDArray[np.float64]  # (N, 3) saturated, finite command
    terms: ControlTerms
    rho1: NDArray[np.float64]  # (3,)
    rho2: NDArray[np.float64]  # (3,)
    q1: NDArray[np.float64]
    q2: NDArray[np.float64]
    u_avoid: NDArray[np.float64]
    avoid_active: NDArray[np.bool_]  # (N, M)
    nonfinite: NDArray[np.bool_]  # (N,): the raw command was NaN/inf (those entries zeroed)
    saturated: NDArray[np.bool_]  # (N,): |u| was cut to a_max
    raw_norm: NDArray[np.float64]  # (N,): |u| before saturation


AVOID_NONE, AVOID_BOUNDED, AVOID_PRINTED = 0, 1, 2
#: |xi| past which the push between vehicles fades (to 0 at |xi| = 1) on that axis
VEHICLE_FADE = 0.8


@kernel
def command_kernel(
    P: NDArray, Q: NDArray, q1: NDArray, q2: NDArray, delta: NDArray, gamma: NDArray,
    rho1: NDArray, rho2: NDArray, K1: NDArray, K2: NDArray, v_max: float, feedforward: bool,
    a_max: float, avoid_form: int, K3: NDArray, ac: NDArray, ob: ObstacleArrays,
    a_printed: float, terms: NDArray, u_av: NDArray, ids: NDArray,
    grp: NDArray, Pn: NDArray, Qn: NDArray, idn: NDArray, grpn: NDArray, vc: NDArray,
    delta_all: NDArray, Pa: NDArray, Qa: NDArray,
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """(15)-(19) and saturation given the filter outputs: ``(u, |u| raw, saturated, nonfinite,
    active pairs)``; ``terms`` (7, N, 3) and ``u_av`` (N, 3) are filled in place.

    ``P``, ``Q`` are the states the law tracks with (the measured ones, or in the reference
    setpoint modes the reference, :mod:`gcs_ptpf.core.setpoint`); ``Pa``, ``Qa`` the states the
    collision prediction (birds and vehicles) uses. The drivers pass the law's own states: in
    the reference modes the avoidance then steers the reference, which the vehicle follows;
    predicting from the measured (delayed) states instead fed the vehicle's delay back into the
    law through the push (measured: paper_flight on ardupilot 0 -> 11 violations, field_lawnmower
    on px4 0 -> 17) and did not keep the vehicles further apart.

    The rows (states P, Q; ids, groups) are also pushed off the other vehicles (states Pn, Qn;
    ids idn, groups grpn; a row may be among them, it is skipped by id; ``delta_all`` every
    vehicle's formation offset, by id) when ``vc[0]`` is on
    (:func:`~gcs_ptpf.core.separation.vehicle_repulsion_kernel`); ``u_av`` is the whole
    avoidance term, obstacles plus vehicles. ``ob``: the obstacles at this instant, every kind
    in one struct of arrays (:class:`~gcs_ptpf.core.obstacles.ObstacleArrays`)."""
    control_kernel(P, Q, q1, q2, delta, gamma, rho1, rho2, K1, K2, v_max, feedforward, terms)
    u = terms[6].copy()
    n, m = P.shape[0], ob.position.shape[0]
    active = np.zeros((n, m), dtype=np.bool_)
    u_av[:] = 0.0
    if m > 0 and avoid_form == AVOID_BOUNDED:
        ua, active = repulsion_kernel(Pa, Qa, ob, K3, ac)
        u_av[:] = ua
        u = u + ua
    elif m > 0 and avoid_form == AVOID_PRINTED:
        xi2 = np.minimum(np.maximum(terms[4], -0.999999), 0.999999)
        mu2 = 2.0 / (rho2 * (1.0 - xi2 * xi2))
        ua, active = printed_avoidance_kernel(Pa, Qa, ob, K3, ac, terms[5], mu2,
                                              a_printed)
        u_av[:] = ua
        u = u + ua
    if vc[0] > 0.5 and avoid_form != AVOID_NONE:
        uv, _cnt = vehicle_repulsion_kernel(Pa, Qa, ids, grp, Pn, Qn, idn, grpn, K3, vc, delta,
                                            delta_all)
        # The envelope wins: on an axis where this vehicle's own |xi1| or |xi2| is past
        # VEHICLE_FADE the push fades linearly to 0 at the envelope's edge (docs/separation.md).
        xi = np.maximum(np.abs(terms[1]), np.abs(terms[4]))
        fade = np.minimum(np.maximum((1.0 - xi) / (1.0 - VEHICLE_FADE), 0.0), 1.0)
        uv = uv * np.where(np.isfinite(fade), fade, 0.0)
        u_av += uv
        u = u + uv
    u_sat, norm, saturated, nonfinite = saturate_kernel(u, a_max)
    return u_sat, norm, saturated, nonfinite, active


@kernel
def law_kernel(
    F: NDArray, idx: NDArray, w: NDArray, D: NDArray, b: NDArray, ref: NDArray, Fb: NDArray,
    fc: NDArray, hf: float,
    P: NDArray, Q: NDArray, delta: NDArray, gamma: NDArray, rho1: NDArray, rho2: NDArray,
    K1: NDArray, K2: NDArray, v_max: float, feedforward: bool, a_max: float, avoid_form: int,
    K3: NDArray, ac: NDArray, ob: ObstacleArrays, a_printed: float,
    terms: NDArray, u_av: NDArray, ids: NDArray, grp: NDArray, vc: NDArray, Pa: NDArray,
    Qa: NDArray,
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """One tick of the whole law for all agents: advance the filters (12)-(14') over the
    sub-steps in ``ref`` (none: no advance), then :func:`command_kernel` (every vehicle sees
    every other of its group; ``Pa``, ``Qa`` the measured states avoidance predicts from)."""
    if ref.shape[0] > 0:
        nb = neighbour_sums(F, idx, w)
        filter_substeps(F, nb, D, b, ref, Fb, fc, hf)
    return command_kernel(P, Q, F[0], F[1], delta, gamma, rho1, rho2, K1, K2, v_max,
                          feedforward, a_max, avoid_form, K3, ac, ob, a_printed,
                          terms, u_av, ids, grp, Pa, Qa, ids, grp, vc, delta, Pa, Qa)


class LawArrays:
    """The constant arrays of a :class:`LawConfig`, laid out once for the kernels."""

    def __init__(self, cfg: LawConfig) -> None:
        self.set_graph(cfg.graph)
        self.Fb = np.ascontiguousarray(np.stack(cfg.reference.bounds))
        self.fc = filter_constants(cfg.filter)
        c = cfg.controller
        self.K1 = np.asarray(c.K1, dtype=float)
        self.K2 = np.asarray(c.K2, dtype=float)
        self.v_max = float(c.v_max)
        self.feedforward = bool(c.feedforward)
        self.a_max = float(c.a_max)
        self.delta = np.ascontiguousarray(cfg.delta, dtype=float)
        self.gamma = np.ascontiguousarray(cfg.gamma, dtype=float)
        av = cfg.avoidance
        if av is None:
            self.avoid_form = AVOID_NONE
            self.K3 = np.zeros(3)
            self.ac = np.array([1.0, 0.0, 1.0, 0.1, 1e-6, 0.05])
        else:
            self.avoid_form = AVOID_BOUNDED if av.form == "bounded" else AVOID_PRINTED
            self.K3 = np.asarray(av.K3, dtype=float)
            self.ac = avoidance_constants(av)
        self.a_printed = self.a_max if np.isfinite(self.a_max) else (
            av.a_brake if av is not None else 10.0)
        n = cfg.count
        self.ids = np.arange(n, dtype=np.int64)
        self.groups = (np.zeros(n, dtype=np.int64) if cfg.groups is None
                       else np.ascontiguousarray(cfg.groups, dtype=np.int64))
        self.vc = vehicle_constants(av)  # array form (numpy)
        self.vc_loops = self.vc.copy()
        self.vc_loops[9] = 1.0  # element loops (the compiled twin)
        self.vc_all = self.vc.copy()  # rows = every vehicle: batch blocks, when the groups are
        self.vc_all[10] = float(group_block(self.groups))

    def set_graph(self, g: Graph) -> None:
        """Lay out the graph's arrays: in-neighbour table, pinning ``b`` and ``D = sum_j a_ij +
        b_i``. A lost vehicle (no edges, no pin in the graph) gets ``b = D = 1`` here: its row of
        (12)-(14') follows P_d alone, finite (``D = 0`` would make the estimator's 0/0), heard by
        no one, and the same in every driver (the simulator's compiled loop included)."""
        self.idx, self.w = g.neighbour_table()
        self.b = g.pinning.reshape(-1, 1).astype(float)
        self.lost = np.array(sorted(g.lost), dtype=np.int64)
        self.b[self.lost] = 1.0
        self.D = g.in_degree.reshape(-1, 1) + self.b
        #: (N, 1) 1.0 for the vehicles in the graph, 0.0 for the lost (their command is zeroed)
        self.active = g.active.astype(float).reshape(-1, 1)

    def vc_for(self, n: int, all_rows: bool = False) -> NDArray[np.float64]:
        """The vehicle constants for a kernel :func:`choose`-n for ``n`` vehicles (``all_rows``:
        the rows are every vehicle, as in :meth:`FormationLaw.step`)."""
        if compiled(n):
            return self.vc_loops
        return self.vc_all if all_rows else self.vc


def group_block(groups: NDArray[np.int64]) -> int:
    """``b`` when the groups are two or more consecutive blocks of ``1 < b <= 64`` vehicles (the
    Monte Carlo batch: group = index // b), else 0 (then the pairs are searched)."""
    n = groups.shape[0]
    if n == 0 or groups[0] != 0 or groups[-1] == 0:
        return 0
    b = int(np.searchsorted(groups, 1))
    if not 1 < b <= 64 or n % b or not np.array_equal(groups, np.arange(n) // b):
        return 0
    return b


class FormationLaw:
    """The vectorised all-agents law. Call :meth:`start` once, then :meth:`step` per tick."""

    def __init__(self, config: LawConfig) -> None:
        self.config = config
        self.arrays = LawArrays(config)
        self.state: FilterState | None = None
        self.t_filter = 0.0
        self._no_obstacles = NO_OBSTACLES.arrays()
        self._no_ref = np.zeros((0, 2, 3))
        self._rho_at: tuple[float, NDArray, NDArray] | None = None
        n = config.count
        #: the latest state given for each vehicle, and those of the previous tick (what
        #: :meth:`command_rows` pushes off from); NaN: not known yet, pairs with nothing
        self.known_P = np.full((n, 3), np.nan)
        self.known_Q = np.zeros((n, 3))
        self.prev_P = np.full((n, 3), np.nan)
        self.prev_Q = np.zeros((n, 3))
        self._tick = -np.inf

    def start(self, t0: float = 0.0) -> None:
        self.state = FilterState.initial(
            self.config.count, self.config.reference, t0, self.config.filter_initial
        )
        self.t_filter = t0
        self.known_P[:] = np.nan
        self.known_Q[:] = 0.0
        self.prev_P[:] = np.nan
        self.prev_Q[:] = 0.0
        self._tick = -np.inf

    def _roll(self, t: float) -> None:
        """A new tick: the states given so far become the previous tick's."""
        if t != self._tick:
            self.prev_P[:] = self.known_P
            self.prev_Q[:] = self.known_Q
            self._tick = t

    def step(
        self,
        t: float,
        P: NDArray[np.float64],
        Q: NDArray[np.float64],
        obstacles: Obstacles | None = None,
    ) -> LawOutput:
        """Advance the filters to ``t`` and evaluate (15)-(19) on mission-frame states (N, 3)."""
        if self.state is None:
            self.start(t)
        assert self.state is not None
        cfg = self.config
        dt = t - self.t_filter
        if dt > 0:
            n = substep_count(dt, cfg.filter)
            ref = reference_table(cfg.reference, self.t_filter, dt, n)
            hf = dt / n
        else:
            ref, hf = self._no_ref, 0.0
        rho1 = cfg.position_envelope.rho(t)
        rho2 = cfg.velocity_envelope.rho(t)
        obs = obstacles.arrays() if obstacles else self._no_obstacles
        out = self.step_arrays(t, ref, hf, np.ascontiguousarray(P, dtype=float),
                               np.ascontiguousarray(Q, dtype=float), rho1, rho2, obs)
        return out

    def step_arrays(
        self, t: float, ref: NDArray, hf: float, P: NDArray, Q: NDArray, rho1: NDArray,
        rho2: NDArray, ob: ObstacleArrays,
    ) -> LawOutput:
        """:meth:`step` with its time-dependent inputs precomputed (the simulator's fast path)."""
        assert self.state is not None
        a = self.arrays
        F = self.state.data
        n = F.shape[1]
        terms = np.empty((7, n, 3))
        u_av = np.empty((n, 3))
        u, norm, sat, nonf, active = choose(law_kernel, n)(
            F, a.idx, a.w, a.D, a.b, ref, a.Fb, a.fc, hf, P, Q, a.delta, a.gamma, rho1, rho2,
            a.K1, a.K2, a.v_max, a.feedforward, a.a_max, a.avoid_form, a.K3, a.ac,
            ob, a.a_printed, terms, u_av, a.ids, a.groups, a.vc_for(n, True), P, Q,
        )
        if a.lost.size:  # a lost vehicle is commanded nothing (replace_graph)
            u[a.lost] = 0.0
        if ref.shape[0]:
            self.t_filter = t
        self._roll(t)
        self.known_P[:] = P
        self.known_Q[:] = Q
        return LawOutput(t, u, ControlTerms(terms), rho1, rho2, F[0].copy(), F[1].copy(), u_av,
                         active, nonf, sat, norm)

    # --- the same step in two parts, for a loop that answers each vehicle as its sample arrives

    def advance(self, t: float) -> None:
        """Bring the filters (12)-(14') to ``t``: the part of :meth:`step` that needs no vehicle
        state. Then :meth:`command_rows` for the vehicles, in any order and grouping."""
        if self.state is None:
            self.start(t)
        assert self.state is not None
        self._roll(t)
        dt = t - self.t_filter
        if dt <= 0:
            return
        cfg, a = self.config, self.arrays
        n = substep_count(dt, cfg.filter)
        F = self.state.data
        nb = choose(neighbour_sums, F.shape[1])(F, a.idx, a.w)
        ref = reference_table(cfg.reference, self.t_filter, dt, n)
        choose(filter_substeps, F.shape[1])(F, nb, a.D, a.b, ref, a.Fb, a.fc, dt / n)
        self.t_filter = t

    def replace_graph(self, graph: Graph | GraphRepair, validate: bool = True) -> None:
        """Put ``graph`` (or a :class:`~gcs_ptpf.core.repair.GraphRepair`'s graph) in force from
        the next filter advance on, keeping every filter state (docs/graph-repair.md).

        Only the neighbour table, the in-degrees ``D`` and the pinning ``b`` of (12)-(14')
        change; the states q1, q2, F1, F2 are integrator states, so they stay continuous: the
        new graph changes their rates, not their values (no re-initialisation, no jump). The
        graph's lost vehicles are inactive (:attr:`LawArrays.active`): no one hears them any
        more, their command is zero, and their filter row runs on as a lone pinned agent (in
        the arrays only, :meth:`LawArrays.set_graph`) so that it stays finite. ``validate=False``
        takes a graph that breaks Assumption 1 (a test's negative control: an orphan with no
        in-neighbour and no pin has ``D = 0`` and its filter turns NaN).
        """
        g = graph.graph if isinstance(graph, GraphRepair) else graph
        if g.count != self.config.count:
            raise TopologyError(f"replacement graph has {g.count} vehicles, the law {self.config.count}")
        if validate:
            g.validate()
        self.config = replace(self.config, graph=g)
        self.arrays.set_graph(g)

    def command_rows(
        self, t: float, rows: NDArray[np.int64], P: NDArray[np.float64], Q: NDArray[np.float64],
        obstacles: Obstacles | None = None, measured: tuple[NDArray, NDArray] | None = None,
    ) -> LawOutput:
        """(15)-(19) for the vehicles ``rows`` only, on their states (len(rows), 3), with the
        filters as they are (see :meth:`advance`). Each row's command depends only on its own
        state and, for vehicle avoidance, on the other vehicles' states of the previous tick
        (the last given for each), whatever the grouping and order of this tick's rows: so a
        replay reproduces the live loop's numbers from the telemetry alone. That is one tick of
        staleness against :meth:`step` (which pushes off this tick's states): the same numbers
        when the vehicles hold still, within a tick's motion otherwise."""
        assert self.state is not None
        cfg, a = self.config, self.arrays
        F = self.state.data
        k = rows.shape[0]
        if self._rho_at is None or self._rho_at[0] != t:  # once per tick, not per group
            self._rho_at = (t, cfg.position_envelope.rho(t), cfg.velocity_envelope.rho(t))
        rho1, rho2 = self._rho_at[1], self._rho_at[2]
        obs = obstacles.arrays() if obstacles else self._no_obstacles
        terms = np.empty((7, k, 3))
        u_av = np.empty((k, 3))
        q1 = F[0][rows]
        q2 = F[1][rows]
        Pr = np.ascontiguousarray(P, dtype=float)
        Qr = np.ascontiguousarray(Q, dtype=float)
        # avoidance predicts from the measured states (``measured``: when the law tracks a
        # reference instead, gcs_ptpf.core.setpoint); the other vehicles are known by those too
        Pm, Qm = (Pr, Qr) if measured is None else (np.ascontiguousarray(measured[0], dtype=float),
                                                    np.ascontiguousarray(measured[1], dtype=float))
        self._roll(t)
        self.known_P[rows] = Pm
        self.known_Q[rows] = Qm
        nk = max(k, self.known_P.shape[0])
        u, norm, sat, nonf, active = choose(command_kernel, nk)(
            Pr, Qr, q1, q2,
            a.delta[rows], a.gamma[rows], rho1, rho2, a.K1, a.K2, a.v_max, a.feedforward, a.a_max,
            a.avoid_form, a.K3, a.ac, obs, a.a_printed, terms, u_av, a.ids[rows], a.groups[rows],
            self.prev_P, self.prev_Q, a.ids, a.groups, a.vc_for(nk), a.delta, Pm, Qm,
        )
        if a.lost.size:
            u[np.isin(rows, a.lost)] = 0.0  # a lost vehicle is commanded nothing
        return LawOutput(t, u, ControlTerms(terms), rho1, rho2, q1, q2, u_av, active, nonf, sat, norm)


class AgentLaw:
    """The law for one agent ``index`` (0-based): own state + in-neighbours' messages only."""

    def __init__(self, config: LawConfig, index: int) -> None:
        self.config = config
        self.index = index
        g = config.graph
        self.weights = g.in_weights(index)
        self.pinning = float(g.pinning[index])
        self.lost = index in g.lost
        self.arrays = LawArrays(config)
        self.delta = self.arrays.delta[index : index + 1].copy()
        self.gamma = self.arrays.gamma[index : index + 1].copy()
        self.message: FilterMessage | None = None
        self.t_filter = 0.0

    @property
    def in_neighbours(self) -> list[int]:
        return sorted(self.weights)

    def replace_graph(self, graph: Graph | GraphRepair, validate: bool = True) -> None:
        """This agent's row of :meth:`FormationLaw.replace_graph`: new in-neighbour weights and
        pinning from the next step on, own filter state kept (no jump). If this agent is among
        the graph's lost vehicles its command is zero and its filter runs on as a lone pinned
        agent, as its row of :class:`FormationLaw` does."""
        g = graph.graph if isinstance(graph, GraphRepair) else graph
        if g.count != self.config.count:
            raise TopologyError(f"replacement graph has {g.count} vehicles, the law {self.config.count}")
        if validate:
            g.validate()
        self.config = replace(self.config, graph=g)
        self.weights = g.in_weights(self.index)
        self.pinning = float(g.pinning[self.index])
        self.lost = self.index in g.lost

    def start(self, t0: float = 0.0) -> FilterMessage:
        st = FilterState.initial(1, self.config.reference, t0, self.config.filter_initial)
        self.message = st.agent(0)
        self.t_filter = t0
        return self.message

    def step(
        self,
        t: float,
        P: ArrayLike,
        Q: ArrayLike,
        messages: dict[int, FilterMessage],
        obstacles: Obstacles | None = None,
        states: dict[int, StateMessage] | None = None,
    ) -> tuple[LawOutput, FilterMessage]:
        """Advance the own filter to ``t`` with the neighbours' last messages, then control.

        ``states``: the other vehicles' states received (agent index -> message), for vehicle
        avoidance; with every vehicle's state of this tick the command is the vectorised law's.
        Returns the output (arrays of one row) and the message to publish.
        """
        if self.message is None:
            self.start(t)
        assert self.message is not None
        if t > self.t_filter:
            self.message = advance_agent(
                self.message, self.weights, 1.0 if self.lost else self.pinning, messages,
                self.config.reference, self.t_filter, t - self.t_filter, self.config.filter,
            )
            self.t_filter = t
        cfg, a, m = self.config, self.arrays, self.message
        rho1 = cfg.position_envelope.rho(t)
        rho2 = cfg.velocity_envelope.rho(t)
        obs = (obstacles if obstacles is not None else NO_OBSTACLES).arrays()
        terms = np.empty((7, 1, 3))
        u_av = np.empty((1, 3))
        q1 = m.data[0:1].copy()
        q2 = m.data[1:2].copy()
        known = states or {}
        others = sorted(j for j in known if j != self.index)
        Pn = np.array([known[j].position for j in others], dtype=np.float64).reshape(-1, 3)
        Qn = np.array([known[j].velocity for j in others], dtype=np.float64).reshape(-1, 3)
        idn = np.array(others, dtype=np.int64)
        u, norm, sat, nonf, active = choose(command_kernel, 1)(
            np.asarray(P, dtype=float).reshape(1, 3), np.asarray(Q, dtype=float).reshape(1, 3),
            q1, q2, self.delta, self.gamma, rho1, rho2, a.K1, a.K2, a.v_max, a.feedforward,
            a.a_max, a.avoid_form, a.K3, a.ac, obs, a.a_printed, terms, u_av,
            a.ids[self.index : self.index + 1], a.groups[self.index : self.index + 1], Pn, Qn, idn,
            a.groups[idn], a.vc_for(1), a.delta, np.asarray(P, dtype=float).reshape(1, 3),
            np.asarray(Q, dtype=float).reshape(1, 3),
        )
        if self.lost:
            u[:] = 0.0
        out = LawOutput(t, u, ControlTerms(terms), rho1, rho2, q1, q2, u_av, active, nonf, sat, norm)
        return out, m
