"""Vehicle-vehicle separation: a broad phase over pairs, the repulsion between vehicles and the
separation metric. Kernels (numba-compatible, also plain numpy); see docs/separation.md.

Every vehicle carries an id (its row in the whole swarm) and a group (the Monte Carlo batch
flies K independent copies of a mission as one swarm: vehicles of different copies never see
each other). A *row* is a vehicle whose command (or metric) is computed; an *other* is a
vehicle whose state it is given (all of them in the vectorised law, the received ones in the
per-agent law).

Broad phase (:func:`candidate_pairs`): all row x other pairs when there are at most
:data:`BRUTE_PAIRS` of them (N <= 200), else a sort-and-sweep: the others are sorted on
``group * span + coordinate`` along the axis of largest spread and each row's candidates are
one contiguous range of that order (two binary searches), so the work is
O((N + candidates) log N) instead of O(N^2). Both return the pairs within ``reach`` (centre
distance) of the same group and different id, row-major (rows ascending).

Repulsion (:func:`vehicle_repulsion_kernel`): the other vehicles are moving obstacles of radius
``separation`` (centre distance wanted) with safety margin ``margin``: the same prediction
(4)-(8) (closest approach over the horizon; threat iff the predicted miss distance is below
``separation + margin``), the same bounded push on the clearance
``x = d - separation - dis_brake`` (zero at ``x = margin``), plus a sidestep
``lateral * s`` across the line of sight: towards the component across it of the predicted miss
vector (what widens the closest approach) plus the slots' offset ``delta_i - delta_j`` (a pair
side by side steps past each other in slot order), blended with a step to the vehicle's own right
(``e_z x n``) that decides the pairs in line, head-on or one behind the other, which would
otherwise stall nose to nose or nose to tail. The sum over a vehicle's neighbours is clamped
to ``cap`` (m/s^2): a bounded term in (19) whatever the number of neighbours (docs/separation.md:
how that term and the envelope guarantee interact).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.avoidance import GRAD_CAP, pair_gradients, pair_prediction
from gcs_ptpf.core.controller import clamp_rows
from gcs_ptpf.core.jit import kernel

#: row x other pairs up to which the broad phase checks every pair (N = 200 vehicles)
BRUTE_PAIRS = 40_000

#: ... and up to which the element loops do (the cell list pays off sooner there)
BRUTE_LOOPS = 4096

#: m: how far the predicted miss across the line of sight must be to outweigh the step to the right
SIDE_BLEND = 0.1

#: the vehicle constants vector ``vc`` of the kernels (``loops``: set by the caller when the
#: kernel runs compiled, for :func:`vehicle_push_loops`)
VC_FIELDS = ("on", "separation", "margin", "horizon", "a_brake", "min_clearance", "eps", "cap",
             "lateral", "loops")


@kernel
def block_pairs(k: int, blk: int) -> tuple[NDArray, NDArray]:
    """Every ordered pair (i, j != i) within consecutive blocks of ``blk`` rows, rows ascending
    (``blk - 1`` per row): the Monte Carlo batch's copies, no search needed."""
    c = blk - 1
    ii = np.repeat(np.arange(k), c)
    base = (ii // blk) * blk
    r = np.arange(k * c) % c
    jj = base + r + np.where(r >= ii - base, 1, 0)
    return ii, jj


@kernel
def candidate_pairs(
    P: NDArray, ids: NDArray, grp: NDArray, Pn: NDArray, idn: NDArray, grpn: NDArray,
    reach: NDArray, blk: int,
) -> tuple[NDArray, NDArray, NDArray]:
    """Pairs (row i of P, other j of Pn) of the same group, different ids and centre distance
    ``<= reach[i]`` (per row): ``(i, j, d)``, rows ascending. Non-finite positions pair with
    nothing. ``blk > 1``: the rows are the others and the groups are consecutive blocks of
    ``blk`` (the caller vouches), so the pairs are :func:`block_pairs`."""
    k, m = P.shape[0], Pn.shape[0]
    if k == 0 or m == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
    if blk > 1 and k == m and k % blk == 0:
        bi, bj = block_pairs(k, blk)
        rel = P[bi] - P[bj]
        dd = np.sqrt((rel * rel).sum(axis=1))
        sel = np.nonzero((dd <= reach[bi]) & np.isfinite(dd))[0]
        return bi[sel], bj[sel], dd[sel]
    rmax = reach.max()
    if k * m <= BRUTE_PAIRS or not np.isfinite(rmax):
        rel = P.reshape(k, 1, 3) - Pn.reshape(1, m, 3)
        dd = np.sqrt((rel * rel).sum(axis=2))
        ok = (dd <= reach.reshape(k, 1)) & np.isfinite(dd) \
            & (grp.reshape(k, 1) == grpn.reshape(1, m)) \
            & (ids.reshape(k, 1) != idn.reshape(1, m))
        flat = np.nonzero(ok.ravel())[0]
        return flat // m, flat % m, dd.ravel()[flat]
    # Sort and sweep along the axis of largest spread of the (finite) others.
    fin_n = np.isfinite(Pn[:, 0]) & np.isfinite(Pn[:, 1]) & np.isfinite(Pn[:, 2])
    if not fin_n.any():
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
    lo = np.empty(3)
    spread = np.empty(3)
    for a in range(3):
        col = Pn[:, a][fin_n]
        lo[a] = col.min()
        spread[a] = col.max() - lo[a]
    ax = int(np.argmax(spread))
    span = spread[ax] + 4.0 * rmax + 1.0
    key_n = np.where(fin_n, grpn * span + (Pn[:, ax] - lo[ax]), np.inf)
    order = np.argsort(key_n, kind="mergesort")
    ks = key_n[order]
    fin_r = np.isfinite(P[:, 0]) & np.isfinite(P[:, 1]) & np.isfinite(P[:, 2])
    x = np.minimum(np.maximum(P[:, ax] - lo[ax], -2.0 * rmax), spread[ax] + 2.0 * rmax)
    key_r = grp * span + np.where(fin_r, x, 0.0)
    first = np.searchsorted(ks, key_r - reach)
    last = np.searchsorted(ks, key_r + reach, side="right")
    cnt = np.where(fin_r, last - first, 0)
    total = int(cnt.sum())
    ii = np.repeat(np.arange(k), cnt)
    start = np.cumsum(cnt) - cnt
    jj = order[np.arange(total) - start[ii] + first[ii]]
    rel = P[ii] - Pn[jj]
    dd = np.sqrt((rel * rel).sum(axis=1))
    ok = (dd <= reach[ii]) & (grp[ii] == grpn[jj]) & (ids[ii] != idn[jj])
    sel = np.nonzero(ok)[0]
    return ii[sel], jj[sel], dd[sel]


@kernel
def vehicle_repulsion_kernel(
    P: NDArray, Q: NDArray, ids: NDArray, grp: NDArray, Pn: NDArray, Qn: NDArray, idn: NDArray,
    grpn: NDArray, K3: NDArray, vc: NDArray, Dr: NDArray, Dall: NDArray,
) -> tuple[NDArray, NDArray]:
    """Repulsion (k, 3) of the rows from the other vehicles, and each row's count of active
    neighbours (k,). ``vc`` = [on, separation, margin, horizon, a_brake, min_clearance, eps, cap,
    lateral] (:data:`VC_FIELDS`); ``Dr`` the rows' formation offsets, ``Dall`` every vehicle's
    (indexed by id: the others' are ``Dall[idn]``)."""
    k = P.shape[0]
    u = np.zeros((k, 3))
    count = np.zeros(k, dtype=np.int64)
    if vc[0] < 0.5 or k == 0 or Pn.shape[0] == 0:
        return u, count
    if vc[9] > 0.5:
        return vehicle_push_loops(P, Q, ids, grp, Pn, Qn, idn, grpn, K3, vc, Dr, Dall)
    sep, margin, a_brake = vc[1], vc[2], vc[4]
    sq = (Q * Q).sum(axis=1)
    sqn = (Qn * Qn).sum(axis=1)
    sq = np.where(np.isfinite(sq), sq, 0.0)
    sqn = np.where(np.isfinite(sqn), sqn, 0.0)
    # a push needs d <= separation + margin + dis_brake, and dis_brake <= |Q_i - Q_j|^2 / 2a
    vr = np.sqrt(sq) + np.sqrt(sqn.max())
    reach = sep + margin + vr * vr / (2.0 * a_brake)
    ii, jj, _d = candidate_pairs(P, ids, grp, Pn, idn, grpn, reach, int(vc[10]))
    if ii.size == 0:
        return u, count
    c = np.array([margin, vc[3], a_brake, vc[5], vc[6], 0.05])
    vrel = Q[ii] - Qn[jj]
    rad = np.full(ii.size, sep)
    rel = P[ii] - Pn[jj]
    d, closing, dt, _dmin, threat, _brake, clearance, unit = pair_prediction(rel, vrel, rad, c)
    on = threat & (clearance <= margin)
    if not on.any():
        return u, count
    gP, gQ = pair_gradients(d, closing, unit, vrel, a_brake)
    grad = gP + gQ
    # Sidestep: across the line of sight, towards where the predicted miss vector
    # (rel + vrel dt: what widens the closest approach) and the slots' offset (delta_i - delta_j:
    # where the formation wants i relative to j, so a pair side by side steps past in slot
    # order) point; blended with a step to the vehicle's own right, e_z x n (e_x x n when
    # stacked), that decides a pair in line with both (head-on, or one behind the other).
    # Antisymmetric in the pair.
    miss = rel + vrel * dt.reshape(-1, 1) + (Dr[ii] - Dall[idn[jj]])
    along = (miss * unit).sum(axis=1)
    side = miss - along.reshape(-1, 1) * unit
    rx = -unit[:, 1]
    ry = unit[:, 0]
    rz = np.zeros_like(rx)
    rn = np.sqrt(rx * rx + ry * ry)
    flat = rn < 1e-6
    rx = np.where(flat, 0.0, rx)
    ry = np.where(flat, -unit[:, 2], ry)
    rz = np.where(flat, unit[:, 1], rz)
    rn = np.sqrt(rx * rx + ry * ry + rz * rz)
    side[:, 0] += SIDE_BLEND * rx / np.maximum(rn, 1e-12)
    side[:, 1] += SIDE_BLEND * ry / np.maximum(rn, 1e-12)
    side[:, 2] += SIDE_BLEND * rz / np.maximum(rn, 1e-12)
    sn = np.sqrt((side * side).sum(axis=1))
    side = side / np.maximum(sn, 1e-12).reshape(-1, 1)
    grad += vc[8] * side
    gnorm = np.sqrt((grad * grad).sum(axis=1))
    grad = grad * np.minimum(1.0, GRAD_CAP / np.maximum(gnorm, 1e-12)).reshape(-1, 1)
    x = np.maximum(clearance, vc[5])
    mag = np.where(on, 1.0 / x - 1.0 / margin, 0.0)
    push = grad * mag.reshape(-1, 1) * K3
    # per-row sums of the active pairs (rows ascending): segment sums of running sums, no loop
    sel = np.nonzero(on)[0]
    rows = ii[sel]
    pv = push[sel]
    last = np.ones(sel.size, dtype=np.bool_)
    last[:-1] = rows[1:] != rows[:-1]
    ends = np.nonzero(last)[0]
    who = rows[ends]
    n_before = np.zeros(ends.size, dtype=np.int64)
    n_before[1:] = ends[:-1] + 1
    count[who] = ends + 1 - n_before
    for a in range(3):
        cs = np.cumsum(pv[:, a])
        seg = cs[ends].copy()
        seg[1:] -= cs[ends[:-1]]
        col = np.zeros(k)
        col[who] = seg
        u[:, a] = col
    return clamp_rows(u, vc[7]), count


@kernel
def vehicle_push_loops(
    P: NDArray, Q: NDArray, ids: NDArray, grp: NDArray, Pn: NDArray, Qn: NDArray, idn: NDArray,
    grpn: NDArray, K3: NDArray, vc: NDArray, Dr: NDArray, Dall: NDArray,
) -> tuple[NDArray, NDArray]:
    """:func:`vehicle_repulsion_kernel` as element loops, broad phase and push fused (no pair
    arrays): what the compiled twin runs (``vc[9]`` on), ~10x faster there than the array form,
    ~100x slower as plain Python. The same pairs and the same arithmetic per pair; the sums may
    add in another order (last-bit differences)."""
    k, m = P.shape[0], Pn.shape[0]
    u = np.zeros((k, 3))
    count = np.zeros(k, dtype=np.int64)
    sep, margin, horizon, a_brake, xmin, eps, lateral = vc[1], vc[2], vc[3], vc[4], vc[5], vc[6], vc[8]
    vn = 0.0
    for j in range(m):
        s = Qn[j, 0] * Qn[j, 0] + Qn[j, 1] * Qn[j, 1] + Qn[j, 2] * Qn[j, 2]
        if np.isfinite(s) and s > vn:
            vn = s
    vn = np.sqrt(vn)
    reach_r = np.full(k, -1.0)  # < 0: the row pairs with nothing
    for i in range(k):
        qi = np.sqrt(Q[i, 0] * Q[i, 0] + Q[i, 1] * Q[i, 1] + Q[i, 2] * Q[i, 2])
        if np.isfinite(qi) and np.isfinite(P[i, 0]) and np.isfinite(P[i, 1]) and np.isfinite(P[i, 2]):
            vr = qi + vn
            reach_r[i] = sep + margin + vr * vr / (2.0 * a_brake)
    # Broad phase: all pairs when few; else a uniform grid (cell list) over (group, x, y): the
    # others counting-sorted by cell, each row looks at the cells its own reach covers. Cells
    # are half the largest reach (a row scans at most 5 x 5), coarser when the swarm is spread
    # out (at most ~4 per vehicle and group). Vertically the swarm is thin: no z cells.
    brute = k * m <= BRUTE_LOOPS
    order = np.arange(m)
    start = np.zeros(2, dtype=np.int64)
    lox, loy, hix, hiy, w, ncx, ncy, g0, ng = 0.0, 0.0, 0.0, 0.0, 1.0, 1, 1, 0, 1
    if not brute:
        lox = np.inf
        loy = np.inf
        hix = -np.inf
        hiy = -np.inf
        g0 = grpn.min()
        for j in range(m):
            if np.isfinite(Pn[j, 0]) and np.isfinite(Pn[j, 1]) and np.isfinite(Pn[j, 2]):
                lox = min(lox, Pn[j, 0])
                hix = max(hix, Pn[j, 0])
                loy = min(loy, Pn[j, 1])
                hiy = max(hiy, Pn[j, 1])
        if not np.isfinite(lox):
            return u, count
        ng = int(grpn.max() - g0) + 1
        w = max(reach_r.max(), 1e-3) / 2.0
        budget = 4 * (m // ng) + 64  # cells per group
        while (int((hix - lox) / w) + 1) * (int((hiy - loy) / w) + 1) > budget:
            w *= 1.5
        ncx = int((hix - lox) / w) + 1
        ncy = int((hiy - loy) / w) + 1
        if ng * ncx * ncy > 16 * m + 4096:  # very many groups: all pairs (still grouped)
            brute = True
        else:
            nb = ng * ncx * ncy
            start = np.zeros(nb + 1, dtype=np.int64)
            bins = np.full(m, -1, dtype=np.int64)
            for j in range(m):
                if np.isfinite(Pn[j, 0]) and np.isfinite(Pn[j, 1]) and np.isfinite(Pn[j, 2]):
                    cx = min(int((Pn[j, 0] - lox) / w), ncx - 1)
                    cy = min(int((Pn[j, 1] - loy) / w), ncy - 1)
                    b = ((grpn[j] - g0) * ncx + cx) * ncy + cy
                    bins[j] = b
                    start[b + 1] += 1
            for b in range(nb):
                start[b + 1] += start[b]
            fill = start[:-1].copy()
            order = np.empty(m, dtype=np.int64)
            for j in range(m):
                b = bins[j]
                if b >= 0:
                    order[fill[b]] = j
                    fill[b] += 1
            order = order[: start[nb]]
    for i in range(k):
        reach = reach_r[i]
        if reach < 0:
            continue
        c0x, c1x, c0y, c1y, g = 0, 0, 0, 0, 0
        if not brute:
            g = grp[i] - g0
            x = P[i, 0] - lox
            y = P[i, 1] - loy
            if (g < 0 or g >= ng or x < -reach or x > (hix - lox) + reach or y < -reach
                    or y > (hiy - loy) + reach):
                continue
            c0x = min(max(int(np.floor((x - reach) / w)), 0), ncx - 1)
            c1x = min(max(int(np.floor((x + reach) / w)), 0), ncx - 1)
            c0y = min(max(int(np.floor((y - reach) / w)), 0), ncy - 1)
            c1y = min(max(int(np.floor((y + reach) / w)), 0), ncy - 1)
        r2 = reach * reach
        for cx in range(c0x, c1x + 1):
            if brute:
                q0, q1 = 0, m
            else:
                col = (g * ncx + cx) * ncy
                q0 = start[col + c0y]
                q1 = start[col + c1y + 1]
            for q in range(q0, q1):
                j = order[q]
                rx = P[i, 0] - Pn[j, 0]
                ry = P[i, 1] - Pn[j, 1]
                rz = P[i, 2] - Pn[j, 2]
                d2 = rx * rx + ry * ry + rz * rz
                if not d2 <= r2 or grp[i] != grpn[j] or ids[i] == idn[j]:
                    continue
                d = np.sqrt(d2)
                vx = Q[i, 0] - Qn[j, 0]
                vy = Q[i, 1] - Qn[j, 1]
                vz = Q[i, 2] - Qn[j, 2]
                dd = max(d, 1e-12)
                nx, ny, nz = rx / dd, ry / dd, rz / dd
                closing = vx * nx + vy * ny + vz * nz
                v2 = vx * vx + vy * vy + vz * vz
                dt = -(rx * vx + ry * vy + rz * vz) / v2 if v2 > eps else 0.0
                dt = min(max(dt, 0.0), horizon)
                mx, my, mz = rx + vx * dt, ry + vy * dt, rz + vz * dt
                if not np.sqrt(mx * mx + my * my + mz * mz) <= sep + margin:
                    continue
                approach = max(-closing, 0.0)
                clearance = d - sep - approach * approach / (2.0 * a_brake)
                if not clearance <= margin:
                    continue
                cc = approach / a_brake
                gx = nx + cc * (vx - closing * nx) / dd + cc * nx
                gy = ny + cc * (vy - closing * ny) / dd + cc * ny
                gz = nz + cc * (vz - closing * nz) / dd + cc * nz
                jd = idn[j]
                sx = mx + Dr[i, 0] - Dall[jd, 0]
                sy = my + Dr[i, 1] - Dall[jd, 1]
                sz = mz + Dr[i, 2] - Dall[jd, 2]
                along = sx * nx + sy * ny + sz * nz
                sx, sy, sz = sx - along * nx, sy - along * ny, sz - along * nz
                hx, hy, hz = -ny, nx, 0.0
                if np.sqrt(hx * hx + hy * hy) < 1e-6:
                    hx, hy, hz = 0.0, -nz, ny
                hn = max(np.sqrt(hx * hx + hy * hy + hz * hz), 1e-12)
                sx += SIDE_BLEND * hx / hn
                sy += SIDE_BLEND * hy / hn
                sz += SIDE_BLEND * hz / hn
                sn = max(np.sqrt(sx * sx + sy * sy + sz * sz), 1e-12)
                gx += lateral * sx / sn
                gy += lateral * sy / sn
                gz += lateral * sz / sn
                gn = np.sqrt(gx * gx + gy * gy + gz * gz)
                scale = min(1.0, GRAD_CAP / max(gn, 1e-12))
                mag = (1.0 / max(clearance, xmin) - 1.0 / margin) * scale
                u[i, 0] += gx * mag * K3[0]
                u[i, 1] += gy * mag * K3[1]
                u[i, 2] += gz * mag * K3[2]
                count[i] += 1
    return clamp_rows(u, vc[7]), count


@kernel
def separation_kernel(
    t: float, P: NDArray, grp: NDArray, judged: NDArray, near: NDArray, sep_f: NDArray,
    sep_i: NDArray,
) -> None:
    """Fold one sample's vehicle-vehicle distances into the running separation metrics, in place.

    ``sep_f`` = [min separation, its time, airborne height, separation, collision distance,
    reach, block size (batch copies; 0: none)]; ``sep_i`` = [vehicle row a, row b of the
    minimum, separation violations, vehicle collisions]; ``near`` (N,) each vehicle's running
    nearest-neighbour distance. Only pairs of judged vehicles that are both at or above the
    airborne height count (docs/separation.md).
    Counts are per pair (unordered) and sample. ``reach`` bounds the pairs looked at (inf:
    all); a minimum above it is not seen (it stays at its initial inf).
    """
    n = P.shape[0]
    if n < 2:
        return
    ok = judged & (P[:, 2] >= sep_f[2])
    ids = np.arange(n)
    blk = int(sep_f[6])
    if blk > 1:  # batch copies: a vehicle not judged has no position
        Pj = P.copy()
        for i in range(n):
            if not ok[i]:
                Pj[i, 0] = np.nan
        ii, jj, d = candidate_pairs(Pj, ids, grp, Pj, ids, grp, np.full(n, sep_f[5]), blk)
    else:
        g = np.where(ok, grp, -1 - ids)  # a vehicle not judged is alone in its own group
        ii, jj, d = candidate_pairs(P, ids, g, P, ids, g, np.full(n, sep_f[5]), 0)
    if ii.size == 0:
        return
    # each vehicle's nearest: the first of its pairs sorted by (row, distance)
    o = np.argsort(ii + d / (d.max() + 1.0))
    rs = ii[o]
    first = np.ones(rs.size, dtype=np.bool_)
    first[1:] = rs[1:] != rs[:-1]
    who = rs[first]
    near[who] = np.minimum(near[who], d[o][first])
    up = np.nonzero(ii < jj)[0]
    if up.size == 0:
        return
    du = d[up]
    q = int(np.argmin(du))
    if du[q] < sep_f[0]:
        sep_f[0] = du[q]
        sep_f[1] = t
        sep_i[0] = ii[up[q]]
        sep_i[1] = jj[up[q]]
    sep_i[2] += int((du < sep_f[3]).sum())
    sep_i[3] += int((du < sep_f[4]).sum())


@kernel
def nearest_neighbour(P: NDArray, grp: NDArray, reach: float) -> NDArray:
    """Each vehicle's distance (N,) to its nearest neighbour of the same group (inf: none within
    ``reach``; ``reach = inf``: exact)."""
    n = P.shape[0]
    ids = np.arange(n)
    out = np.full(n, np.inf)
    ii, _jj, d = candidate_pairs(P, ids, grp, P, ids, grp, np.full(n, reach), 0)
    for q in range(ii.size):
        if d[q] < out[ii[q]]:
            out[ii[q]] = d[q]
    return out
