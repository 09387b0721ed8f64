"""Distributed second-order leader filters (12)-(13) with a stable bound estimator for (14).

Per agent ``i`` and axis (the three axes decouple; arrays are (N, 3))::

    z1 = sum_j a_ij (q1_i - q1_j) + b_i (q1_i - P_d)          (text before (12))
    z2 = sum_j a_ij (q2_i - q2_j) + b_i (q2_i - dP_d)
    s  = c2 z1 + c1 z2
    dq1 = q2,  dq2 = -c2 z1 - c1 z2 - c0 q2 - c0 sw(s) (F1h + F2h)          (12), (13)

``sw`` is ``sign`` (the paper) or ``tanh(s / width)`` (no chattering at a fixed step).

Bound estimator, in place of (14) (which integrates ``b_i (F - X_d) >= 0`` forever and feeds
disagreement back with a positive sign: it diverges, docs/equations.md)::

    dFph_i = -g [ sum_j a_ij (Fph_i - Fph_j) + b_i (Fph_i - Fp) ],  p = 1, 2

with ``F1 = sup |dP_d|`` and ``F2 = sup |ddP_d|`` known at the pinned agents: a stable
consensus that brings every agent's estimate to the pinned value.

Sampled, distributed integration. An agent only hears its in-neighbours once per control tick,
so over ``[t_k, t_k+1]`` it integrates its own filter with the neighbours' messages from
``t_k`` extrapolated to first order (``q1_j + q2_j tau``, ``q2_j`` and ``F_j`` held) and the
reference (at pinned agents) evaluated at every sub-step. The vectorised all-agents step below
and the per-agent step compute exactly that, hence the same numbers. The tanh switch is
integrated linearly-implicitly (its slope ``c0 F c1 D / width`` is stiff: 1200 1/s for the
paper's gains and width 0.01), so any sub-step is stable; ``sign`` has no slope to linearise:
it enters explicitly, as printed, and chatters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.jit import choose, kernel
from gcs_ptpf.core.reference import Reference


@dataclass(frozen=True)
class FilterParams:
    """Gains of (13) and of the bound estimator. The paper: c0 = 2, c1 = 6, c2 = 12."""

    # The defaults are the mission's ([filter], docs/missions.md); the metadata holds the
    # mission file's checks (gcs_ptpf/config_reader.py read_fields).
    c0: float = field(default=2.0, metadata={"gt": 0})
    c1: float = field(default=6.0, metadata={"gt": 0})
    c2: float = field(default=12.0, metadata={"gt": 0})
    switch: str = field(default="tanh", metadata={"choices": ("tanh", "sign")})
    #: tanh boundary layer [m/s-ish: s has units of c2 * m]
    width: float = field(default=0.01, metadata={"gt": 0})
    estimator_gain: float = field(default=1.0, metadata={"gt": 0})
    #: s; filter sub-step inside one control interval
    max_substep: float = field(default=0.02, metadata={"gt": 0})

    def __post_init__(self) -> None:
        if not self.c0 >= 1:
            raise ValueError(f"filter.c0 must be >= 1 (paper, after (14)), got {self.c0}")
        if not self.c1 > self.c0 + 1:
            raise ValueError(f"filter.c1 must exceed c0 + 1 = {self.c0 + 1}, got {self.c1}")
        if not math.isclose(self.c2, self.c0 * self.c1, rel_tol=1e-9):
            raise ValueError(f"filter.c2 must equal c0 * c1 = {self.c0 * self.c1}, got {self.c2}")
        if self.switch not in ("tanh", "sign"):
            raise ValueError(f"filter.switch must be 'tanh' or 'sign', got {self.switch!r}")
        if not self.width > 0:
            raise ValueError(f"filter.width must be > 0, got {self.width}")
        if not self.estimator_gain > 0:
            raise ValueError("filter.estimator_gain must be > 0")
        if not self.max_substep > 0:
            raise ValueError("filter.max_substep must be > 0")


@dataclass
class FilterState:
    """All agents' filter states as one (4, N, 3) array: rows q1, q2, F1-hat, F2-hat.

    q1 estimates P_d, q2 estimates dP_d, F1/F2 estimate sup |dP_d| and sup |ddP_d|.
    """

    data: NDArray[np.float64]

    @property
    def q1(self) -> NDArray[np.float64]:
        return self.data[0]

    @property
    def q2(self) -> NDArray[np.float64]:
        return self.data[1]

    @property
    def F1(self) -> NDArray[np.float64]:
        return self.data[2]

    @property
    def F2(self) -> NDArray[np.float64]:
        return self.data[3]

    @property
    def count(self) -> int:
        return self.data.shape[1]

    def copy(self) -> FilterState:
        return FilterState(self.data.copy())

    def agent(self, i: int) -> FilterMessage:
        """What agent ``i`` publishes to its out-neighbours."""
        return FilterMessage(self.data[:, i, :].copy())

    @classmethod
    def initial(
        cls, count: int, reference: Reference, t0: float, mode: str = "reference"
    ) -> FilterState:
        """Initial filter states.

        ``"reference"``: every agent starts at ``P_d(t0), dP_d(t0)`` with the bound estimates at
        the reference's own bounds ``F1, F2``: the mission plan, which every vehicle loads before
        take-off, contains the reference. (Starting the estimates at zero, each hop of a chain
        lags a moving leader until the consensus has carried F down it: 0.8 m at the sixth
        vehicle 2 s in.) ``"zero"``: all states zero, the estimator starts from nothing.
        """
        data = np.zeros((4, count, 3))
        if mode == "reference":
            data[0] = reference.position(t0)
            data[1] = reference.velocity(t0)
            F1, F2 = reference.bounds
            data[2] = F1
            data[3] = F2
        elif mode != "zero":
            raise ValueError(f"filter initial mode must be 'reference' or 'zero', got {mode!r}")
        return cls(data)


@dataclass(frozen=True)
class FilterMessage:
    """One agent's filter state (4, 3) [q1, q2, F1, F2], as sent to its out-neighbours.

    This is the whole payload of the distributed mode: 12 numbers per agent per tick.
    """

    data: NDArray[np.float64]

    @property
    def q1(self) -> NDArray[np.float64]:
        return self.data[0]

    @property
    def q2(self) -> NDArray[np.float64]:
        return self.data[1]


def filter_constants(params: FilterParams) -> NDArray[np.float64]:
    """The kernel's constant vector [c0, c1, c2, 1/width, tanh?, estimator gain]."""
    return np.array([
        params.c0, params.c1, params.c2, 1.0 / params.width,
        1.0 if params.switch == "tanh" else 0.0, params.estimator_gain,
    ])


def substep_count(dt: float, params: FilterParams) -> int:
    """Filter sub-steps over an interval of ``dt`` seconds."""
    return max(1, math.ceil(dt / params.max_substep - 1e-9))


def reference_table(reference: Reference, t0: float, dt: float, n: int) -> NDArray[np.float64]:
    """P_d and dP_d at the ends of the ``n`` sub-steps of ``[t0, t0 + dt]``: shape (n, 2, 3).

    The ends, because the implicit step evaluates the dynamics there: inputs taken at the
    sub-step's start would lag a moving reference by one sub-step per hop of the graph."""
    ts = t0 + (dt / n) * np.arange(1, n + 1)
    out = np.empty((n, 2, 3))
    out[:, 0] = reference.position(ts)
    out[:, 1] = reference.velocity(ts)
    return out


@kernel
def neighbour_sums(F: NDArray, idx: NDArray, w: NDArray) -> NDArray:
    """``sum_j a_ij F[:, j]`` for every agent from the padded in-neighbour table: (4, N, 3)."""
    out = w[:, 0:1] * F[:, idx[:, 0]]  # one gather of all four rows per neighbour slot
    for c in range(1, idx.shape[1]):
        out = out + w[:, c : c + 1] * F[:, idx[:, c]]
    return out


@kernel
def filter_substeps(
    F: NDArray, nb: NDArray, D: NDArray, b: NDArray, ref: NDArray, Fb: NDArray,
    c: NDArray, h: float,
) -> None:
    """Integrate (12)-(13) and the bound estimator over ``len(ref)`` sub-steps of ``h``, in place.

    ``F`` (4, N, 3) filter states; ``nb`` (4, N, 3) in-neighbour sums of the messages at the
    interval start; ``D`` = sum_j a_ij + b_i and ``b`` (N, 1); ``ref`` (n, 2, 3) P_d, dP_d at the
    sub-steps; ``Fb`` (2, 3) the pinned bounds F1, F2; ``c`` from :func:`filter_constants`.
    """
    c0, c1, c2, inv_w, use_tanh, g = c[0], c[1], c[2], c[3], c[4], c[5]
    q1 = F[0].copy()
    q2 = F[1].copy()
    n1, n2 = nb[0], nb[1]
    # The bound estimates move slowly: held over the interval in the switch gain, and advanced
    # exactly at the end (a linear relaxation towards the neighbours' and the pinned values).
    c0Fs = c0 * (F[2] + F[3])
    c0Fs_w = c0Fs * inv_w
    # Linearly implicit Euler (q1 advanced with the new q2): with J1 = df/dq1 = -c2 D G and
    # J2 = df/dq2 = -(c1 D G + c0), G the switch's slope factor,
    #     dq2 = h (f0 + h J1 q2) / (1 - h^2 J1 - h J2) = h (f0 - h c2 D G q2) / (a0 + a1 D G).
    # Stable for any h (the tanh switch is stiff: slope c0 F c1 D / width).
    a0 = 1.0 + h * c0
    a1 = h * h * c2 + h * c1
    hc2 = h * c2
    for k in range(ref.shape[0]):
        # Neighbours extrapolated to first order from their messages at the interval start, to
        # the sub-step's end (where the implicit step evaluates z).
        z1 = D * q1 - n1 - ((k + 1) * h) * n2 - b * ref[k, 0]
        z2 = D * q2 - n2 - b * ref[k, 1]
        s = c2 * z1 + c1 * z2
        if use_tanh > 0.5:
            th = np.tanh(s * inv_w)
            f0 = -(s + c0 * q2 + c0Fs * th)
            DG = D * (1.0 + c0Fs_w * (1.0 - th * th))
        else:
            f0 = -(s + c0 * q2 + c0Fs * np.sign(s))
            DG = D * np.ones_like(s)
        q2 = q2 + h * (f0 - hc2 * DG * q2) / (a0 + a1 * DG)
        q1 = q1 + h * q2
    decay = np.exp(-(g * h * ref.shape[0]) * D)
    for r in (2, 3):
        target = (nb[r] + b * Fb[r - 2]) / D
        F[r] = target + (F[r] - target) * decay
    F[0] = q1
    F[1] = q2


def advance_all(
    state: FilterState,
    table: tuple[NDArray, NDArray],
    degree: NDArray,
    pinning: NDArray,
    reference: Reference,
    t0: float,
    dt: float,
    params: FilterParams,
) -> FilterState:
    """Vectorised step of every agent's filter over ``[t0, t0 + dt]`` (messages at ``t0``).

    ``degree`` and ``pinning`` are (N, 1): ``D_i = sum_j a_ij + b_i`` and ``b_i``.
    """
    if dt <= 0:
        return state
    n = substep_count(dt, params)
    F = state.data.copy()
    nb = choose(neighbour_sums, F.shape[1])(F, table[0], table[1])
    choose(filter_substeps, F.shape[1])(F, nb, degree, pinning, reference_table(reference, t0, dt, n),
                    np.stack(reference.bounds), filter_constants(params), dt / n)
    return FilterState(F)


def message_sums(weights: dict[int, float], messages: dict[int, FilterMessage]) -> tuple[NDArray, float]:
    """In-neighbour sums (4, 1, 3) and degree for one agent, from its neighbours' messages.

    The per-agent form: exactly what an agent on its own machine receives. A missing message
    raises ``KeyError`` naming the neighbour; the caller decides how to degrade.
    """
    nb = np.zeros((4, 1, 3))
    for j in sorted(weights):
        if j not in messages:
            raise KeyError(f"no filter message from in-neighbour {j + 1}")
        nb[:, 0, :] += weights[j] * messages[j].data
    return nb, float(sum(weights.values()))


def advance_agent(
    own: FilterMessage,
    weights: dict[int, float],
    pinning: float,
    messages: dict[int, FilterMessage],
    reference: Reference,
    t0: float,
    dt: float,
    params: FilterParams,
) -> FilterMessage:
    """Per-agent step: needs only the agent's own state and its in-neighbours' messages."""
    if dt <= 0:
        return own
    nb, deg = message_sums(weights, messages)
    n = substep_count(dt, params)
    F = own.data.reshape(4, 1, 3).copy()
    choose(filter_substeps, 1)(F, nb, np.array([[deg + pinning]]), np.array([[pinning]]),
                    reference_table(reference, t0, dt, n), np.stack(reference.bounds),
                    filter_constants(params), dt / n)
    return FilterMessage(F[:, 0, :])
