"""Figures of a recorded run, after the paper's simulation study (Huang et al. 2022, Figs 5-11).

Every function takes a :class:`~gcs_ptpf.trajectory.Trajectory` (the same record the simulator,
the live loop and the replay fill) and returns a :class:`matplotlib.figure.Figure`;
:func:`save_all` writes them all as PNGs:

==========================  ===========================================================  =========
file                        content                                                      paper
==========================  ===========================================================  =========
``tracks_3d.png``           3D tracks, reference ``P_d``, obstacles' paths               Fig. 5
``top_view.png``            x-y view, formation slots ``P_d + delta`` at a few instants,  Fig. 6
                            closest approach to each obstacle with ``R`` / ``R+dis_saf``
``position_errors.png``     ``e1 = P - q1 - delta`` per axis with ``±rho1``               Fig. 7
``normalised_errors.png``   ``xi1``, ``xi2`` per axis with the ``±1`` bounds              Fig. 7
``ablation_errors.png``     ``e1`` with the PTPF and with ``rho = rho0`` side by side     Fig. 8
``obstacle_distances.png``  vehicle-obstacle distances, ``R``, ``R + dis_saf``, shading   Fig. 9
                            where avoidance is active
``velocities.png``          velocities per axis with the reference velocity              Fig. 10
``accelerations.png``       commanded accelerations per axis and ``|u|`` vs ``a_max``     Fig. 11
==========================  ===========================================================  =========

matplotlib is imported inside the functions (``import gcs_ptpf`` must not need it) and only
its object API is used, never pyplot: no global backend switch, no figure manager to leak
figures into, and PNGs are rendered with Agg without a screen. A vehicle keeps its colour in
every figure. Above :data:`MAX_INDIVIDUAL` vehicles only a subset (evenly spaced plus the worst
ones) is drawn as lines and the whole swarm as a min-max band, so a 1000-vehicle record stays
legible and fast.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from contextvars import ContextVar
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.trajectory import VEHICLE_FIELDS, Trajectory

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

AXES = ("x", "y", "z")
AXIS_LABELS = ("x (east)", "y (north)", "z (up)")
#: above this many vehicles, draw a subset as lines and the rest as a band
MAX_INDIVIDUAL = 12
#: longer records are thinned to about this many samples per line (far above pixel resolution)
MAX_POINTS = 4000
#: samples x vehicles up to which the top view finds closest approaches at full resolution
FULL_RESOLUTION_BUDGET = 2_000_000
DPI = 110
LEGEND_FONTSIZE = 8.0
#: obstacles get dark colours that are not in the vehicles' tab10/tab20 palettes
OBSTACLE_COLOURS = ("#4d4d4d", "#8b1a1a", "#6b4e16", "#1f4e5f", "#5b2c6f", "#2e5e2e")
REFERENCE_STYLE: dict[str, Any] = {"color": "black", "ls": "--", "lw": 1.3}
ENVELOPE_STYLE: dict[str, Any] = {"color": "black", "ls": "--", "lw": 1.0}
# limits are black like the envelopes: every tab10 colour may be a vehicle's
LIMIT_STYLE: dict[str, Any] = {"color": "black", "ls": "-.", "lw": 1.2}
RADIUS_STYLE: dict[str, Any] = {"color": "black", "ls": "-", "lw": 1.5}
SAFETY_STYLE: dict[str, Any] = {"color": "black", "ls": "--", "lw": 1.1}
BAND_STYLE: dict[str, Any] = {"color": "0.6", "alpha": 0.35, "lw": 0}
CLOSEST_STYLE: dict[str, Any] = {"color": "black", "ls": ":", "lw": 2.2}

#: the figure files :func:`save_all` writes, in order (ablation only when given)
FIGURE_NAMES = (
    "tracks_3d", "top_view", "position_errors", "normalised_errors", "obstacle_distances",
    "vehicle_separation", "velocities", "accelerations", "ablation_errors",
)


# ---------------------------------------------------------------------------------------------
# shared plumbing


@dataclass(frozen=True)
class _Plan:
    """Which vehicles are drawn as lines, in which colour and with which label."""

    indices: tuple[int, ...]  # vehicle indices (into the N axis) drawn individually
    colours: tuple[Any, ...]  # one per index
    labels: tuple[str, ...]  # one per index
    band: bool  # True when the swarm is too big: draw a min-max band of all vehicles too


def _numbers(traj: Trajectory) -> list[int]:
    n = traj.count
    nums = list(traj.vehicle_numbers)
    return nums if len(nums) == n else list(range(1, n + 1))


def _plan(traj: Trajectory) -> _Plan:
    """Vehicle subset and colours; deterministic in the record so every figure agrees."""
    import matplotlib as mpl

    n = traj.count
    nums = _numbers(traj)
    if n <= MAX_INDIVIDUAL:
        idx = list(range(n))
        band = False
    else:
        # evenly spaced vehicles plus the ones a reader wants to see: the worst on each measure
        shown = {int(i) for i in np.linspace(0, n - 1, 5).round()}
        if traj.t.size:
            shown.add(int(np.argmax(_finite(np.abs(traj.xi1)).max(axis=(0, 2)))))
            shown.add(int(np.argmax(_finite(np.abs(traj.xi2)).max(axis=(0, 2)))))
            if traj.radii.size:
                clearance = _distances(traj) - traj.radii[None, None, :]
                shown.add(int(np.argmin(_finite(clearance, fill=np.inf).min(axis=(0, 2)))))
        idx = sorted(shown)
        band = True
    cmap = mpl.colormaps["tab10" if len(idx) <= 10 else "tab20"]
    colours = tuple(cmap(k % cmap.N) for k in range(len(idx)))
    labels = tuple(f"UAV {nums[i]}" for i in idx)
    return _Plan(tuple(idx), colours, labels, band)


def _finite(a: NDArray[np.float64], fill: float = 0.0) -> NDArray[np.float64]:
    return np.where(np.isfinite(a), a, fill)


def _heights(traj: Trajectory) -> NDArray[np.float64]:
    """(M,) obstacle heights: 0 for a sphere, > 0 for a cylinder (gcs_ptpf.core.obstacles)."""
    m = traj.obstacles.shape[1] if traj.obstacles.ndim == 3 else 0
    out = np.zeros(m)
    if traj.obstacle_heights is not None:  # (a record cut to fewer obstacles keeps the first)
        h = np.asarray(traj.obstacle_heights, dtype=float).ravel()[:m]
        out[: h.size] = h
    return out


def _distances(traj: Trajectory) -> NDArray[np.float64]:
    """Distance of each vehicle to each obstacle's axis segment (a sphere: its centre) as
    (K, N, M), shared by the figures of one :func:`save_all` call."""
    return _shared("distances", traj, _compute_distances)


def _compute_distances(traj: Trajectory) -> NDArray[np.float64]:
    # per obstacle and axis: temporaries stay (K, N) however many obstacles there are
    k, n, m = traj.t.shape[0], traj.count, traj.obstacles.shape[1]
    heights = _heights(traj)
    d = np.zeros((k, n, m))
    for b in range(m):
        acc = d[:, :, b]
        for c in range(3):
            diff = traj.P[:, :, c] - traj.obstacles[:, None, b, c]
            if c == 2 and heights[b] > 0:  # a cylinder: to the nearest point of its axis
                diff = diff - np.clip(diff, 0.0, heights[b])
            acc += diff * diff
        np.sqrt(acc, out=acc)
    return d


def _draw_cylinder(ax: Any, base: NDArray[np.float64], radius: float, height: float,
                   colour: Any) -> None:
    """A vertical cylinder in a 3D axes: base and top circles and four vertical edges."""
    a = np.linspace(0.0, 2.0 * np.pi, 33)
    x, y = base[0] + radius * np.cos(a), base[1] + radius * np.sin(a)
    for z in (base[2], base[2] + height):
        ax.plot(x, y, np.full(a.size, z), color=colour, lw=1.2)
    for q in range(0, 32, 8):
        ax.plot([x[q], x[q]], [y[q], y[q]], [base[2], base[2] + height], color=colour, lw=1.2)


def _thin(traj: Trajectory, max_points: int = MAX_POINTS) -> Trajectory:
    """Every s-th sample (and the last) of a long record; avoidance flags are OR-ed per window.

    OR-ing keeps short avoidance episodes visible after thinning; continuous signals at this
    density are far above the figure's pixel resolution.
    """
    k = traj.t.shape[0]
    if k <= max_points:
        return traj
    step = math.ceil(k / max_points)
    idx = np.arange(0, k, step)
    keep = np.append(idx, k - 1) if idx[-1] != k - 1 else idx
    fields: dict[str, Any] = {f: getattr(traj, f)[keep] for f in (*VEHICLE_FIELDS, "t", "rho1", "rho2",
                                                                   "P_d", "obstacles")}
    active = traj.avoid_active
    if active.size:
        windows = np.logical_or.reduceat(active, idx, axis=0)
        fields["avoid_active"] = windows if keep.size == idx.size else np.concatenate(
            [windows, active[-1:]], axis=0)
    else:
        fields["avoid_active"] = active[keep]
    return replace(traj, **fields)


#: while :func:`save_all` runs: (what, id(trajectory)) -> (trajectory, value), so its figures
#: share the passes over the whole record; None outside it, so a mutated record is re-read
_SHARED: ContextVar[dict[tuple[str, int], tuple[Trajectory, Any]] | None] = ContextVar(
    "gcs_ptpf_figures_shared", default=None)


def _shared(what: str, traj: Trajectory, compute: Callable[[Trajectory], Any]) -> Any:
    """``compute(traj)``, once per :func:`save_all` call (every call outside one)."""
    cache = _SHARED.get()
    if cache is None:
        return compute(traj)
    hit = cache.get((what, id(traj)))
    if hit is not None and hit[0] is traj:  # `is`: an id may be reused after a record is freed
        return hit[1]
    value = compute(traj)
    cache[(what, id(traj))] = (traj, value)
    return value


def _prepare(traj: Trajectory) -> tuple[Trajectory, _Plan]:
    """The thinned record and its vehicle plan (a second or so for 1000 vehicles: shared)."""

    def compute(tr: Trajectory) -> tuple[Trajectory, _Plan]:
        thin = _thin(tr)
        return thin, _plan(thin)

    return _shared("prepare", traj, compute)


def _figure(width: float, height: float) -> Figure:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    return fig


def _note(fig: Figure, text: str) -> Figure:
    """A figure that says why there is nothing to plot (empty record, no obstacles ...)."""
    ax = fig.add_subplot()
    ax.text(0.5, 0.5, text, ha="center", va="center", fontsize=12, transform=ax.transAxes)
    ax.set_axis_off()
    return fig


def _title(fig: Figure, text: str, title: str) -> None:
    fig.suptitle(f"{title}: {text}" if title else text, fontsize=12)


def _legend(fig: Figure, extra: list[tuple[Any, str]] | None = None, plan: _Plan | None = None) -> None:
    """One legend per figure, below the plots: readable for 6 vehicles, bounded for 1000."""
    from matplotlib.lines import Line2D

    handles: list[Any] = []
    labels: list[str] = []
    if plan is not None:
        for c, lab in zip(plan.colours, plan.labels, strict=True):
            handles.append(Line2D([], [], color=c, lw=2))
            labels.append(lab)
        if plan.band:
            from matplotlib.patches import Patch

            handles.append(Patch(**{k: v for k, v in BAND_STYLE.items() if k != "lw"}))
            labels.append("all vehicles (min-max)")
    for h, lab in extra or []:
        handles.append(h)
        labels.append(lab)
    if handles:
        ncols = _legend_columns(labels, fig.get_figwidth() * 72.0)
        fig.legend(handles, labels, loc="outside lower center", ncols=ncols,
                   fontsize=LEGEND_FONTSIZE, frameon=False, handlelength=2.2)


def _legend_columns(labels: list[str], width_pt: float) -> int:
    """The most columns (fewest rows) whose estimated width fits the figure.

    matplotlib fills a legend column by column, the first ``len % ncols`` columns one entry
    longer; a column is as wide as its longest label plus the handle. Widths are estimated
    from character counts (no renderer needed).
    """
    char_pt = 0.55 * LEGEND_FONTSIZE  # average glyph width of the default sans font
    handle_pt = 5.0 * LEGEND_FONTSIZE  # handle, its padding and the column gap
    for ncols in range(min(len(labels), 8), 1, -1):
        rows, large = divmod(len(labels), ncols)
        sizes = [rows + 1] * large + [rows] * (ncols - large)
        starts = np.concatenate([[0], np.cumsum(sizes)])
        width = sum(max((len(lab) for lab in labels[a:b]), default=0) * char_pt + handle_pt
                    for a, b in itertools.pairwise(starts) if b > a)
        if width <= 0.96 * width_pt:
            return ncols
    return 1


def _line(style: dict[str, Any]) -> Any:
    from matplotlib.lines import Line2D

    return Line2D([], [], **style)


def _marker_kw(k: int) -> dict[str, Any]:
    """A single sample has no line to draw: show it as a marker instead."""
    return {"marker": "o", "ms": 4} if k == 1 else {}


def _band(ax: Axes, t: NDArray[np.float64], values: NDArray[np.float64]) -> None:
    """Min-max over vehicles of (K, N) values."""
    with np.errstate(invalid="ignore"):
        lo = np.nanmin(values, axis=1) if values.size else np.zeros_like(t)
        hi = np.nanmax(values, axis=1) if values.size else np.zeros_like(t)
    ax.fill_between(t, lo, hi, **BAND_STYLE)


def _series(ax: Axes, plan: _Plan, t: NDArray[np.float64], values: NDArray[np.float64],
            lw: float = 1.1) -> None:
    """One line per planned vehicle of (K, N) values, plus the band for big swarms."""
    if plan.band:
        _band(ax, t, values)
    mk = _marker_kw(t.size)
    for i, c in zip(plan.indices, plan.colours, strict=True):
        ax.plot(t, values[:, i], color=c, lw=lw, **mk)


def _settling_lines(ax: Axes, traj: Trajectory, p: int) -> bool:
    """Mark the axis' settling time T when it falls inside the record; True if drawn."""
    T = float(traj.settling_time[p]) if traj.settling_time.size == 3 else math.nan
    if traj.t.size and math.isfinite(T) and T > 0 and traj.t[0] <= T <= traj.t[-1]:
        ax.axvline(T, color="0.4", ls=":", lw=1.0)
        return True
    return False


def _time_axis(ax: Axes) -> None:
    ax.set_xlabel("t (s)")


def _grid(axes: Any) -> None:
    for ax in np.ravel(axes):
        ax.grid(alpha=0.3)


# ---------------------------------------------------------------------------------------------
# figures


def tracks_3d(traj: Trajectory, *, title: str = "") -> Figure:
    """Fig. 5: the vehicles' 3D tracks, the reference ``P_d`` and the obstacles' paths."""
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)

    fig = _figure(9.0, 6.0)
    _title(fig, "3D tracks", title)
    if traj.t.size == 0:
        return _note(fig, "no samples recorded")
    tr, plan = _prepare(traj)
    ax = fig.add_subplot(projection="3d")
    mk = _marker_kw(tr.t.size)
    if plan.band:
        # the whole swarm as dots at start and end: 1000 tracks would be a grey blob
        ax.scatter(*tr.P[0].T, s=4, color="0.6", depthshade=False)
        ax.scatter(*tr.P[-1].T, s=4, color="0.3", depthshade=False)
    for i, c in zip(plan.indices, plan.colours, strict=True):
        ax.plot(*tr.P[:, i].T, color=c, lw=1.2, **mk)
        ax.scatter(*tr.P[0, i], color=c, marker="o", s=18, depthshade=False)
    ax.plot(*tr.P_d.T, **REFERENCE_STYLE, **mk)
    extra: list[tuple[Any, str]] = [(_line(REFERENCE_STYLE), "reference P_d")]
    heights = _heights(tr)
    for b in range(tr.obstacles.shape[1]):
        c = OBSTACLE_COLOURS[b % len(OBSTACLE_COLOURS)]
        if heights[b] > 0:  # a static cylinder (pole, tree, mast)
            _draw_cylinder(ax, tr.obstacles[0, b], float(tr.radii[b]), float(heights[b]), c)
            extra.append((_line({"color": c, "lw": 1.2}),
                          f"cylinder {b + 1} (R = {tr.radii[b]:.2f} m, h = {heights[b]:.1f} m)"))
            continue
        ax.plot(*tr.obstacles[:, b].T, color=c, ls=":", lw=1.8, **mk)
        ax.scatter(*tr.obstacles[-1, b], color=c, marker="X", s=40, depthshade=False)
        extra.append((_line({"color": c, "ls": ":", "lw": 1.8, "marker": "X"}),
                      f"obstacle {b + 1} (R = {tr.radii[b]:.2f} m), X = end"))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    # true proportions on x-y, z stretched enough to see the climb and the avoidance dips
    tops = tr.obstacles[:1] + np.stack([np.zeros_like(heights)] * 2 + [heights], axis=1)
    pts = np.concatenate([tr.P.reshape(-1, 3), tr.P_d, tr.obstacles.reshape(-1, 3),
                          tops.reshape(-1, 3)])
    span = np.nanmax(pts, axis=0) - np.nanmin(pts, axis=0) if np.isfinite(pts).any() else np.ones(3)
    span = np.maximum(_finite(span, 1.0), 1e-3)
    ax.set_box_aspect((span[0], span[1], max(span[2], 0.3 * max(span[0], span[1]))), zoom=1.3)
    ax.view_init(elev=22, azim=-60)
    _legend(fig, extra, plan)
    return fig


def top_view(traj: Trajectory, *, snapshots: int = 5, title: str = "") -> Figure:
    """Fig. 6: x-y tracks, obstacle paths, formation slots ``P_d + delta`` at a few instants.

    At each of ``snapshots`` instants the slots are drawn as hollow squares joined by a thin
    line and the vehicles as filled dots, so the formation forming is visible. For each
    obstacle the closest approach is marked with circles of radius ``R`` (filled) and
    ``R + dis_saf`` (dashed) around the obstacle at that instant.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    fig = _figure(8.5, 8.0)
    _title(fig, "top view", title)
    if traj.t.size == 0:
        return _note(fig, "no samples recorded")
    tr, plan = _prepare(traj)
    ax = fig.add_subplot()
    mk = _marker_kw(tr.t.size)
    if plan.band:
        ax.scatter(tr.P[-1, :, 0], tr.P[-1, :, 1], s=3, color="0.5", zorder=1)
    for i, c in zip(plan.indices, plan.colours, strict=True):
        ax.plot(tr.P[:, i, 0], tr.P[:, i, 1], color=c, lw=1.2, **mk)
    ax.plot(tr.P_d[:, 0], tr.P_d[:, 1], **REFERENCE_STYLE, **mk)
    k_count = tr.t.size
    snaps = np.unique(np.linspace(0, k_count - 1, max(snapshots, 1)).round().astype(int))
    idx = np.array(plan.indices)
    for k in snaps:
        slots = tr.P_d[k][None, :] + tr.delta[idx]
        order = np.argsort(slots[:, 0])
        ax.plot(slots[order, 0], slots[order, 1], color="0.55", lw=0.7, zorder=2)
        ax.scatter(slots[:, 0], slots[:, 1], s=36, facecolors="none", edgecolors=plan.colours,
                   marker="s", lw=1.1, zorder=3)
        ax.scatter(tr.P[k, idx, 0], tr.P[k, idx, 1], s=14, color=plan.colours, zorder=4)
        ax.annotate(f"t = {tr.t[k]:.0f} s", (slots[order[0], 0], slots[order[0], 1]),
                    xytext=(-7, 0), textcoords="offset points", fontsize=7, color="0.3",
                    va="center", ha="right")
    extra: list[tuple[Any, str]] = [
        (_line(REFERENCE_STYLE), "reference P_d"),
        (Line2D([], [], ls="none", marker="s", mfc="none", mec="0.3"), "slot P_d + δ"),
        (Line2D([], [], ls="none", marker="o", color="0.3", ms=4), "vehicle at that t"),
    ]
    m = tr.obstacles.shape[1]
    # the true closest approach needs full resolution, unless the record is huge
    exact = traj if traj.t.size * traj.count <= FULL_RESOLUTION_BUDGET else tr
    if m:
        d = _distances(exact)
    for b in range(m):
        c = OBSTACLE_COLOURS[b % len(OBSTACLE_COLOURS)]
        ob = tr.obstacles[:, b]
        ax.plot(ob[:, 0], ob[:, 1], color=c, ls=":", lw=1.8, **mk)
        ax.scatter(ob[-1, 0], ob[-1, 1], color=c, marker="X", s=40)
        db = _finite(d[:, :, b], np.inf)
        if np.isfinite(db).any():
            k, i = (int(x) for x in np.unravel_index(int(np.argmin(db)), db.shape))
            centre = (float(exact.obstacles[k, b, 0]), float(exact.obstacles[k, b, 1]))
            R = float(exact.radii[b])
            ax.add_patch(Circle(centre, R, color=c, alpha=0.35, lw=0))
            if exact.dis_saf > 0:
                ax.add_patch(Circle(centre, R + exact.dis_saf, fill=False, ec=c, ls="--", lw=1.0))
            ax.plot(*exact.P[k, i, :2], marker="*", color=c, ms=9, mec="black", mew=0.5)
            ax.annotate(f"UAV {_numbers(exact)[i]}, {db[k, i]:.2f} m",
                        (float(exact.P[k, i, 0]), float(exact.P[k, i, 1])),
                        xytext=(6, -10), textcoords="offset points", fontsize=7, color=c)
        kind = "cylinder" if _heights(exact)[b] > 0 else "obstacle"
        extra.append((_line({"color": c, "ls": ":", "lw": 1.8, "marker": "X"}),
                      f"{kind} {b + 1} (R = {exact.radii[b]:.2f} m), X = end"))
    if m:
        extra.append((Line2D([], [], ls="none", marker="*", color="0.3", mec="black", ms=8),
                      "closest approach (circles: R, R + dis_saf)"))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    _legend(fig, extra, plan)
    return fig


def position_errors(traj: Trajectory, *, title: str = "") -> Figure:
    """Fig. 7 (top): ``e1 = P - q1 - delta`` per axis with the ``±rho1`` envelope."""
    fig = _figure(9.5, 8.0)
    _title(fig, "position errors e1 = P - q1 - δ", title)
    if traj.t.size == 0:
        return _note(fig, "no samples recorded")
    tr, plan = _prepare(traj)
    axes = fig.subplots(3, 1, sharex=True, squeeze=False)[:, 0]
    _error_panels(axes, tr, plan)
    _time_axis(axes[-1])
    extra = [(_line(ENVELOPE_STYLE), "±ρ1 (envelope)")]
    if any([_settling_lines(ax, tr, p) for p, ax in enumerate(axes)]):  # draw on every axis
        extra.append((_line({"color": "0.4", "ls": ":"}), "settling time T"))
    _legend(fig, extra, plan)
    return fig


def _error_panels(axes: Any, tr: Trajectory, plan: _Plan, ylabel: bool = True) -> None:
    e1 = tr.P - tr.q1 - tr.delta[None, :, :]
    for p, ax in enumerate(axes):
        _series(ax, plan, tr.t, e1[:, :, p])
        ax.plot(tr.t, tr.rho1[:, p], **ENVELOPE_STYLE)
        ax.plot(tr.t, -tr.rho1[:, p], **ENVELOPE_STYLE)
        if ylabel:
            ax.set_ylabel(f"e1 {AXIS_LABELS[p]} (m)")
        ax.grid(alpha=0.3)


def normalised_errors(traj: Trajectory, *, title: str = "") -> Figure:
    """Fig. 7 (bottom): ``xi1 = e1/rho1`` and ``xi2 = e2/rho2`` per axis; the law keeps |xi| < 1."""
    fig = _figure(11.5, 8.0)
    _title(fig, "normalised errors ξ1 = e1/ρ1, ξ2 = e2/ρ2", title)
    if traj.t.size == 0:
        return _note(fig, "no samples recorded")
    tr, plan = _prepare(traj)
    axes = fig.subplots(3, 2, sharex=True, squeeze=False)
    for col, (name, xi) in enumerate((("ξ1", tr.xi1), ("ξ2", tr.xi2))):
        peak = float(np.max(np.abs(xi[np.isfinite(xi)]), initial=0.0))
        lim = max(1.12, 1.05 * peak)
        for p in range(3):
            ax = axes[p, col]
            _series(ax, plan, tr.t, xi[:, :, p])
            ax.axhline(1.0, **LIMIT_STYLE)
            ax.axhline(-1.0, **LIMIT_STYLE)
            ax.set_ylim(-lim, lim)
            ax.set_ylabel(f"{name} {AXIS_LABELS[p]} (-)")
        axes[0, col].set_title(f"{name}: max |{name}| = {peak:.3f}", fontsize=10)
        _time_axis(axes[-1, col])
    _grid(axes)
    _legend(fig, [(_line(LIMIT_STYLE), "±1 (guarantee)")], plan)
    return fig


def obstacle_distances(traj: Trajectory, *, title: str = "") -> Figure:
    """Fig. 9: distance of every vehicle to every obstacle, with ``R`` and ``R + dis_saf``.

    One panel per obstacle, log scale so the metres that matter near ``R`` are readable next
    to the tens of metres far away. Shaded (in the vehicle's colour): intervals where that
    vehicle's avoidance term for that obstacle is active.
    """
    from matplotlib.patches import Patch

    m = traj.obstacles.shape[1] if traj.obstacles.ndim == 3 else 0
    fig = _figure(9.5, 1.0 + 2.6 * max(m, 1))
    _title(fig, "vehicle-obstacle distances", title)
    if traj.t.size == 0:
        return _note(fig, "no samples recorded")
    if m == 0:
        return _note(fig, "no obstacles in this run")
    tr, plan = _prepare(traj)
    d = _distances(tr)
    axes = fig.subplots(m, 1, sharex=True, squeeze=False)[:, 0]
    for b, ax in enumerate(axes):
        R = float(tr.radii[b])
        db = d[:, :, b]
        finite = db[np.isfinite(db)]
        _series(ax, plan, tr.t, db)
        if tr.avoid_active.size:
            if plan.band and tr.avoid_active[:, :, b].any():  # episodes of undrawn vehicles too
                ax.fill_between(tr.t, 0, 1, where=tr.avoid_active[:, :, b].any(axis=1), color="0.5",
                                alpha=0.12, lw=0, transform=ax.get_xaxis_transform(), step="mid")
            for i, c in zip(plan.indices, plan.colours, strict=True):
                on = tr.avoid_active[:, i, b]
                if on.any():
                    ax.fill_between(tr.t, 0, 1, where=on, color=c, alpha=0.18, lw=0,
                                    transform=ax.get_xaxis_transform(), step="mid")
        ax.axhline(R, **RADIUS_STYLE)
        if tr.dis_saf > 0:
            ax.axhline(R + tr.dis_saf, **SAFETY_STYLE)
        ax.set_yscale("log")
        lo = min(float(finite.min()) if finite.size else R, R)
        hi = max(float(finite.max()) if finite.size else R, R + tr.dis_saf)
        ax.set_ylim(max(lo * 0.6, 1e-3), hi * 1.6)
        ax.set_ylabel("distance (m)")
        if finite.size:
            k, i = (int(x) for x in np.unravel_index(int(np.argmin(_finite(db, np.inf))), db.shape))
            who = f"UAV {_numbers(tr)[i]} at t = {tr.t[k]:.1f} s"
            ax.set_title(f"obstacle {b + 1} (R = {R:.2f} m): min distance {db[k, i]:.2f} m, {who}",
                         fontsize=10)
        ax.grid(alpha=0.3, which="both")
    _time_axis(axes[-1])
    extra = [(_line(RADIUS_STYLE), "R (collision)")]
    if tr.dis_saf > 0:
        extra.append((_line(SAFETY_STYLE), "R + dis_saf (avoidance)"))
    extra.append((Patch(color="0.5", alpha=0.3, lw=0), "avoidance active (vehicle colour)"))
    _legend(fig, extra, plan)
    return fig


def vehicle_separation(traj: Trajectory, *, separation: float = 1.5, vehicle_radius: float = 0.5,
                       airborne_height: float = -math.inf, title: str = "") -> Figure:
    """Vehicle-vehicle distances: the closest pair's centre distance over time (and each drawn
    vehicle's nearest neighbour), with ``separation`` and the collision distance ``2 radius``.

    Pairs count as the metrics count them (docs/separation.md): both vehicles at or above
    ``airborne_height``. Log scale, like the obstacle distances.
    """
    fig = _figure(9.5, 4.2)
    _title(fig, "vehicle-vehicle separation", title)
    if traj.t.size == 0:
        return _note(fig, "no samples recorded")
    if traj.count < 2:
        return _note(fig, "one vehicle: no pairs")
    tr, plan = _prepare(traj)
    near = _shared("nearest", tr, lambda t: _nearest(t, airborne_height))
    ax = fig.subplots(1, 1)
    _series(ax, plan, tr.t, near)
    closest = near.min(axis=1)
    finite = np.isfinite(closest)
    ax.plot(tr.t, np.where(finite, closest, np.nan), **CLOSEST_STYLE)
    ax.axhline(separation, **SAFETY_STYLE)
    ax.axhline(2.0 * vehicle_radius, **RADIUS_STYLE)
    ax.set_yscale("log")
    vals = closest[finite]
    lo = min(float(vals.min()) if vals.size else separation, 2.0 * vehicle_radius)
    hi = max(float(np.nanmax(np.where(np.isfinite(near), near, np.nan))) if vals.size else 1.0,
             separation)
    ax.set_ylim(max(lo * 0.6, 1e-2), hi * 1.6)
    ax.set_ylabel("centre distance (m)")
    if vals.size:
        k = int(np.nanargmin(np.where(finite, closest, np.inf)))
        i = int(np.argmin(_finite(near[k], np.inf)))
        d = np.linalg.norm(tr.P[k] - tr.P[k, i], axis=1)
        d[i] = np.inf
        j = int(np.argmin(_finite(d, np.inf)))
        nums = _numbers(tr)
        ax.set_title(f"closest pair: UAVs {nums[min(i, j)]} and {nums[max(i, j)]}, "
                     f"{closest[k]:.2f} m at t = {tr.t[k]:.1f} s", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    _time_axis(ax)
    _legend(fig, [(_line(CLOSEST_STYLE), "closest pair"),
                  (_line(SAFETY_STYLE), f"separation {separation:g} m"),
                  (_line(RADIUS_STYLE), f"2 radius {2 * vehicle_radius:g} m (collision)")], plan)
    return fig


def _nearest(traj: Trajectory, airborne_height: float) -> NDArray[np.float64]:
    """(K, N) distance of each vehicle to its nearest airborne neighbour (inf: none)."""
    from gcs_ptpf.core.separation import nearest_neighbour

    k, n = traj.P.shape[0], traj.P.shape[1]
    out = np.full((k, n), np.inf)
    ids = np.arange(n, dtype=np.int64)
    for s in range(k):
        P = np.ascontiguousarray(traj.P[s], dtype=float)
        grp = np.where(P[:, 2] >= airborne_height, 0, -1 - ids).astype(np.int64)
        out[s] = nearest_neighbour(P, grp, np.inf if n <= 200 else 10.0)
    return out


def velocities(traj: Trajectory, *, title: str = "") -> Figure:
    """Fig. 10: velocities per axis with the reference velocity ``dP_d/dt``."""
    fig = _figure(9.5, 8.0)
    _title(fig, "velocities", title)
    if traj.t.size == 0:
        return _note(fig, "no samples recorded")
    tr, plan = _prepare(traj)
    axes = fig.subplots(3, 1, sharex=True, squeeze=False)[:, 0]
    ref = _reference_velocity(traj)
    if ref is not None and tr is not traj:
        ref = np.stack([np.interp(tr.t, traj.t, ref[:, p]) for p in range(3)], axis=1)
    for p, ax in enumerate(axes):
        _series(ax, plan, tr.t, tr.Q[:, :, p])
        if ref is not None:
            ax.plot(tr.t, ref[:, p], **REFERENCE_STYLE)
        ax.set_ylabel(f"v {AXIS_LABELS[p]} (m/s)")
        ax.grid(alpha=0.3)
    _time_axis(axes[-1])
    _legend(fig, [(_line(REFERENCE_STYLE), "reference dP_d/dt")] if ref is not None else [], plan)
    return fig


def _reference_velocity(traj: Trajectory) -> NDArray[np.float64] | None:
    """dP_d/dt by finite differences; None when it cannot be formed (one sample, bad times)."""
    t = traj.t
    if t.size < 2 or not np.all(np.diff(t) > 0):
        return None
    return np.gradient(traj.P_d, t, axis=0)


def accelerations(traj: Trajectory, *, a_max: float = math.inf, title: str = "") -> Figure:
    """Fig. 11: commanded accelerations per axis and their norm ``|u|`` against ``a_max``."""
    fig = _figure(9.5, 9.5)
    _title(fig, "commanded accelerations u", title)
    if traj.t.size == 0:
        return _note(fig, "no samples recorded")
    tr, plan = _prepare(traj)
    axes = fig.subplots(4, 1, sharex=True, squeeze=False)[:, 0]
    for p in range(3):
        _series(axes[p], plan, tr.t, tr.u[:, :, p], lw=0.9)
        axes[p].set_ylabel(f"u {AXIS_LABELS[p]} (m/s²)")
    norm = np.sqrt(np.einsum("kni,kni->kn", tr.u, tr.u))
    _series(axes[3], plan, tr.t, norm, lw=0.9)
    axes[3].set_ylabel("|u| (m/s²)")
    extra: list[tuple[Any, str]] = []
    if math.isfinite(a_max):
        axes[3].axhline(a_max, **LIMIT_STYLE)
        extra.append((_line(LIMIT_STYLE), f"a_max = {a_max:g} m/s²"))
    peak = float(np.max(norm[np.isfinite(norm)], initial=0.0))
    note = f"peak |u| = {peak:.2f} m/s²"
    if math.isfinite(a_max):
        # oscillation (metrics' saturated_fraction): after the last settling time, the ticks
        # where some vehicle's |u| >= 0.95 a_max are shaded; a limit cycle shows as a solid band
        axes[3].axhline(0.95 * a_max, **{**LIMIT_STYLE, "alpha": 0.5})
        settle = float(np.max(traj.settling_time)) if traj.settling_time is not None else math.inf
        after = tr.t >= settle
        sat = after & (norm >= 0.95 * a_max).any(axis=1)
        if after.any():
            share = float((norm[after] >= 0.95 * a_max).mean())
            note += f"; saturated after settling {100 * share:.1f} % of vehicle-ticks"
            axes[3].axvline(settle, color="0.5", lw=0.8, ls=":")
        if sat.any():
            for ax in axes:
                ax.fill_between(tr.t, 0, 1, where=sat, transform=ax.get_xaxis_transform(),
                                color="tab:red", alpha=0.15, lw=0)
            extra.append((_line({"color": "tab:red", "alpha": 0.3, "lw": 6}),
                          "saturated after settling (|u| >= 0.95 a_max)"))
    axes[3].set_title(note, fontsize=10)
    _grid(axes)
    _time_axis(axes[-1])
    _legend(fig, extra, plan)
    return fig


def ablation_errors(traj: Trajectory, ablation: Trajectory, *, title: str = "") -> Figure:
    """Fig. 8: ``e1`` with the PTPF (left) and with constant envelopes ``rho = rho0`` (right).

    Rows share their y range so the two columns compare at a glance; each panel states the
    largest ``|e1|`` over the last 10 % of the run, where the PTPF has converged.
    """
    fig = _figure(12.0, 8.0)
    _title(fig, "position errors with and without the PTPF", title)
    if traj.t.size == 0 or ablation.t.size == 0:
        return _note(fig, "no samples recorded")
    axes = fig.subplots(3, 2, sharex=True, squeeze=False)
    th_a, plan = _prepare(traj)
    th_b, plan_b = _prepare(ablation)
    if ablation.count == traj.count:
        plan_b = plan  # the main run's vehicles and colours on both sides
    for col, (th, pl, name) in enumerate(((th_a, plan, "with PTPF"),
                                          (th_b, plan_b, "without PTPF (ρ = ρ0)"))):
        _error_panels(axes[:, col], th, pl, ylabel=col == 0)
        e1 = th.P - th.q1 - th.delta[None, :, :]
        tail = th.t >= th.t[0] + 0.9 * (th.t[-1] - th.t[0])
        for p in range(3):
            vals = np.abs(e1[tail, :, p])
            late = float(np.max(vals[np.isfinite(vals)], initial=0.0))
            axes[p, col].text(0.99, 0.95, f"max |e1|, last 10 % of run: {late:.2f} m", ha="right", va="top",
                              fontsize=8, transform=axes[p, col].transAxes,
                              bbox={"fc": "white", "ec": "0.8", "alpha": 0.85})
        axes[0, col].set_title(name, fontsize=10)
        _time_axis(axes[-1, col])
    for p in range(3):
        lo = min(axes[p, 0].get_ylim()[0], axes[p, 1].get_ylim()[0])
        hi = max(axes[p, 0].get_ylim()[1], axes[p, 1].get_ylim()[1])
        axes[p, 0].set_ylim(lo, hi)
        axes[p, 1].set_ylim(lo, hi)
    _legend(fig, [(_line(ENVELOPE_STYLE), "±ρ1 (envelope)")], plan)
    return fig


# ---------------------------------------------------------------------------------------------
# all of them


def save_all(
    trajectory: Trajectory,
    out_dir: str | Path,
    *,
    a_max: float = math.inf,
    ablation: Trajectory | None = None,
    prefix: str = "",
    title: str = "",
    separation: float = 1.5,
    vehicle_radius: float = 0.5,
    airborne_height: float = -math.inf,
) -> list[Path]:
    """Render every figure of ``trajectory`` (and the ablation comparison) as PNGs in ``out_dir``.

    Returns the written paths in :data:`FIGURE_NAMES` order; ``prefix`` is prepended to every
    file name, ``title`` (e.g. the mission name) to every figure's title.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    makers: list[tuple[str, Any]] = [
        ("tracks_3d", lambda: tracks_3d(trajectory, title=title)),
        ("top_view", lambda: top_view(trajectory, title=title)),
        ("position_errors", lambda: position_errors(trajectory, title=title)),
        ("normalised_errors", lambda: normalised_errors(trajectory, title=title)),
        ("obstacle_distances", lambda: obstacle_distances(trajectory, title=title)),
        ("vehicle_separation", lambda: vehicle_separation(
            trajectory, separation=separation, vehicle_radius=vehicle_radius,
            airborne_height=airborne_height, title=title)),
        ("velocities", lambda: velocities(trajectory, title=title)),
        ("accelerations", lambda: accelerations(trajectory, a_max=a_max, title=title)),
    ]
    if ablation is not None:
        makers.append(("ablation_errors", lambda: ablation_errors(trajectory, ablation, title=title)))
    paths = []
    token = _SHARED.set({})
    try:
        for name, make in makers:
            fig = make()
            path = out / f"{prefix}{name}.png"
            fig.savefig(path, dpi=DPI)  # not pyplot-managed: freed when `fig` is rebound
            paths.append(path)
    finally:
        _SHARED.reset(token)
    return paths
