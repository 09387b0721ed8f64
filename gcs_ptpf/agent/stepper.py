"""The distributed law stepper: one agent's law, its neighbours over the bus.

:class:`DistributedLaw` has the interface the live loop asks of a law (``advance``,
``command_rows``, ``state``; :meth:`~gcs_ptpf.live.runner.LiveRunner.make_law`), so
:class:`~gcs_ptpf.agent.runner.AgentRunner` flies one vehicle with the central loop's machinery.

Filters (12)-(14'): tick ``k`` advances this agent's filter from ``t_{k-1}`` to ``t_k = k h``
with its in-neighbours' tick ``k - 1`` messages, exactly the central
:meth:`FormationLaw.advance` (whose neighbour sums are of the states at ``t_{k-1}``), and
publishes the tick-``k`` state. A loop that fell behind advances every skipped tick in turn,
so the filter sequence does not depend on when ticks are flown, only on the messages: with
every message in time it is the central law's to rounding (tests/distributed). A message not in
after ``distributed.wait`` is replaced by the sender's newest older one, extrapolated
``q1 += q2 * age`` (age bounded by ``loss_timeout``) once older than ``distributed.max_age``.

Controller (15)-(19): the vehicle's own state, and for vehicle-vehicle avoidance the other
agents' newest states (older than ``max_age``: extrapolated at constant velocity, bounded; a
lost vehicle where it was last heard of, at rest).

Loss: an agent not heard of (any message) for ``loss_timeout`` mission s is lost; the mission's
graph is repaired for the whole lost set (:func:`~gcs_ptpf.core.repair.repair_graph`: depends on
the set only, so every agent computes the same graph) in the same tick, and the filter goes on
with its new in-neighbours from its own state (no jump). A lost agent heard again rejoins: the
graph is repaired for the smaller set.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.agent.peers import Inbox
from gcs_ptpf.agent.transport import Bus
from gcs_ptpf.agent.wire import encode_clock, encode_filter, encode_state
from gcs_ptpf.core.filters import FilterMessage, FilterState, advance_agent
from gcs_ptpf.core.law import AgentLaw, LawConfig, LawOutput, Obstacles, StateMessage
from gcs_ptpf.core.repair import repair_graph
from gcs_ptpf.core.topology import TopologyError
from gcs_ptpf.mission import DistributedSpec

#: mission s between two re-publications of the agreed start (for agents that (re)join late)
GO_EVERY = 1.0


#: mission s an agent never heard from has to start before it is declared lost
JOIN_GRACE_S = 2.0


@dataclass(frozen=True)

class Keys:
    """``<prefix>/<mission>/<vehicle>/<kind>``, vehicles by their 1-based number."""

    prefix: str
    mission: str

    def of(self, agent: int, kind: str) -> str:
        return f"{self.prefix}/{self.mission}/{agent + 1}/{kind}"

    def every(self, kind: str) -> str:
        return f"{self.prefix}/{self.mission}/*/{kind}"


@dataclass
class Counters:
    ticks: int = 0  # filter advances
    exact_ticks: int = 0  # with every in-neighbour's message of the previous tick
    held: int = 0  # neighbour-ticks on an older message within max_age
    extrapolated: int = 0  # neighbour-ticks on an older message extrapolated (older than max_age)
    missing: int = 0  # neighbour-ticks with no message at all from that neighbour
    state_extrapolated: int = 0  # other-vehicle states extrapolated (older than max_age)


class DistributedLaw:
    """Agent ``index``'s law (full mission ``config``), exchanging messages on ``bus``."""

    def __init__(self, config: LawConfig, index: int, bus: Bus, keys: Keys, spec: DistributedSpec,
                 h: float, speedup: float, event: Callable[..., None] | None = None) -> None:
        self.agent = AgentLaw(config, index)
        self.original = config.graph
        self.index, self.count = index, config.count
        self.bus, self.keys, self.spec, self.h = bus, keys, spec, h
        self.speedup = speedup
        self.event: Callable[..., None] = event or (lambda kind, **info: None)
        self.inbox = Inbox(index, config.count)
        self.k: int | None = None
        self.t_joined = 0.0
        self.lost: dict[int, float] = {}  # agent -> mission s it was declared lost
        self.counters = Counters()
        self.last_exact = True
        self.start_clock: float | None = None
        self._last_go = -math.inf
        self._last_check = 0.0
        self._state_tick: int | None = None
        self._subscribed: set[int] = set()
        bus.subscribe(keys.every("state"), self.inbox.on_message)
        bus.subscribe(keys.every("ready"), self.inbox.on_clock)
        bus.subscribe(keys.every("go"), self.inbox.on_clock)
        self._subscribe_filters()

    # --- the live loop's law interface ---------------------------------------------------

    @property
    def state(self) -> FilterState:
        """This agent's filter state as a one-agent (4, 1, 3) :class:`FilterState`."""
        m = self.agent.message
        data = np.zeros((4, 1, 3)) if m is None else m.data[:, None, :].copy()
        return FilterState(data)

    def start(self, t0: float = 0.0) -> None:
        """Nothing to do until the first tick (:meth:`advance` starts the filter)."""

    def prime(self) -> None:
        """At the agreed start, before the first tick: publish the tick-0 state, so that the
        neighbours' tick 1 has it whatever order the agents' first ticks run in."""
        if self.k is None:
            self._first(0)

    def advance(self, t: float) -> None:
        """Bring the filter to tick ``round(t / h)``, every tick in between in turn."""
        k = round(t / self.h)
        if self.k is None:
            self._first(k)
        assert self.k is not None
        deadline = time.monotonic() + self.spec.wait / max(self.speedup, 1e-9)
        exact = True
        while self.k < k:
            j = self.k + 1
            exact &= self._advance_one(j, deadline)
            self.k = j
        self.last_exact = exact
        self._check_losses(k * self.h)
        if self.start_clock is not None and k * self.h - self._last_go >= GO_EVERY:
            self._last_go = k * self.h
            self.bus.put(self.keys.of(self.index, "go"),
                         encode_clock("go", self.index, self.start_clock, time.time()))

    def command_rows(self, t: float, rows: NDArray[np.int64], P: NDArray[np.float64],
                     Q: NDArray[np.float64], obstacles: Obstacles | None = None,
                     measured: tuple[NDArray, NDArray] | None = None) -> LawOutput:
        """(15)-(19) for this agent's vehicle (``rows`` is ``[0]``), publishing its state."""
        k = round(t / self.h)
        Pm, Qm = (P, Q) if measured is None else measured
        if k != self._state_tick:
            self._state_tick = k
            self.bus.put(self.keys.of(self.index, "state"),
                         encode_state(k, self.index, t, time.time(), Pm[0], Qm[0]))
        out, _msg = self.agent.step(t, P[0], Q[0], {}, obstacles, self._states(t))
        return out

    # --- filters -------------------------------------------------------------------------

    def _first(self, k: int) -> None:
        """The first tick: from the mission's start, or a (re)join from the reference at t_k."""
        t = k * self.h
        if t > self.spec.loss_timeout:
            self.event("joined_late", t=round(t, 3))
            self.agent.start(t)
            self.k, self.t_joined = k, t
        else:
            self.agent.start(0.0)
            self.k = 0
        self._publish_filter(self.k)

    def _publish_filter(self, tick: int) -> None:
        m = self.agent.message
        assert m is not None
        self.bus.put(self.keys.of(self.index, "filter"),
                     encode_filter(tick, self.index, tick * self.h, time.time(), m.data))

    def _advance_one(self, j: int, deadline: float) -> bool:
        """Tick ``j`` of the filter; True if every in-neighbour's tick ``j - 1`` message was used."""
        a = self.agent
        senders = sorted(a.weights)
        want = j - 1
        self.inbox.wait_for(senders, want, deadline)
        msgs: dict[int, FilterMessage] = {}
        exact = True
        c = self.counters
        with self.inbox.cv:
            for s in senders:
                held = self.inbox.filters.get(s, {})
                self.inbox.needed[s] = max(self.inbox.needed.get(s, -(2**62)), want)
                if want in held:
                    msgs[s] = FilterMessage(held[want].data)
                    continue
                exact = False
                older = [tk for tk in held if tk < want]
                if not older:
                    c.missing += 1
                    continue
                p = held[max(older)]
                age = want * self.h - p.t_mission
                data = p.data.copy()
                if age > self.spec.max_age:
                    data[0] += data[1] * min(age, self.spec.loss_timeout)
                    c.extrapolated += 1
                else:
                    c.held += 1
                msgs[s] = FilterMessage(data)
        weights = {s: w for s, w in a.weights.items() if s in msgs}
        assert a.message is not None
        t0, t1 = a.t_filter, j * self.h
        # nothing heard and not pinned: hold the state (a later tick advances over the gap)
        informed = bool(weights) or a.pinning > 0 or a.lost
        if t1 > t0:
            if informed:
                a.message = advance_agent(a.message, weights, 1.0 if a.lost else a.pinning, msgs,
                                          a.config.reference, t0, t1 - t0, a.config.filter)
            a.t_filter = t1
        self._publish_filter(j)
        c.ticks += 1
        c.exact_ticks += exact
        return exact

    # --- other vehicles --------------------------------------------------------------------

    def _states(self, t: float) -> dict[int, StateMessage]:
        out: dict[int, StateMessage] = {}
        with self.inbox.cv:
            items = list(self.inbox.states.items())
        for j, p in items:
            P, Q = p.data[0].copy(), p.data[1].copy()
            if j in self.lost:
                Q[:] = 0.0  # where it was last heard of, at rest
            else:
                age = t - p.t_mission
                if age > self.spec.max_age:
                    P += Q * min(age, self.spec.loss_timeout)
                    self.counters.state_extrapolated += 1
            out[j] = StateMessage(P, Q)
        return out

    # --- loss and repair -------------------------------------------------------------------

    def _check_losses(self, t: float) -> None:
        # After a stall of this process (a jump of its own clock) the messages that arrived
        # meanwhile may not be delivered yet: judge silence from the next tick on, not now.
        stalled = t - self._last_check > 0.5 * self.spec.loss_timeout
        self._last_check = t
        if stalled:
            return
        with self.inbox.cv:
            heard = dict(self.inbox.last_heard)
        changed = False
        for j in range(self.count):
            if j == self.index:
                continue
            last = heard.get(j, -math.inf)
            # an agent never heard from may still be starting (a process that loads its
            # kernels, or is descheduled, for a second): it gets JOIN_GRACE_S, not loss_timeout
            timeout = self.spec.loss_timeout if math.isfinite(last) else \
                max(self.spec.loss_timeout, JOIN_GRACE_S)
            if j not in self.lost and t - max(last, self.t_joined) > timeout:
                self.lost[j] = t
                changed = True
                self.event("neighbour_lost", j + 1, t=round(t, 3),
                           last_heard=round(last, 3) if math.isfinite(last) else None)
            elif j in self.lost and last > self.lost[j]:
                del self.lost[j]
                changed = True
                self.event("neighbour_rejoined", j + 1, t=round(t, 3))
        if changed:
            self._repair(t)

    def _repair(self, t: float) -> None:
        try:
            rep = repair_graph(self.original, sorted(self.lost))
        except TopologyError as exc:
            self.event("graph_repair_failed", t=round(t, 3), error=str(exc))
            return
        self.agent.replace_graph(rep)
        self._subscribe_filters()
        self.event("graph_repair", t=round(t, 3), tick=self.k, **rep.event(),
                   in_neighbours=[j + 1 for j in self.agent.in_neighbours],
                   pinning=self.agent.pinning)

    def _subscribe_filters(self) -> None:
        # Every agent's filter messages, not only the in-neighbours': after a repair the new
        # in-neighbours' recent messages are already held, so the filter goes on at once
        # (O(N^2) messages per tick: fine for the tens of agents one zenoh mesh carries).
        if not self._subscribed:
            self._subscribed.add(-1)
            self.bus.subscribe(self.keys.every("filter"), self.inbox.on_message)

    def report(self) -> dict[str, Any]:
        c = self.counters
        return {"agent": self.index + 1, "ticks": c.ticks, "exact_ticks": c.exact_ticks,
                "held": c.held, "extrapolated": c.extrapolated, "missing": c.missing,
                "state_extrapolated": c.state_extrapolated, "malformed": self.inbox.malformed,
                "lost": sorted(j + 1 for j in self.lost),
                "in_neighbours": [j + 1 for j in self.agent.in_neighbours],
                "links": self.inbox.link_report()}
