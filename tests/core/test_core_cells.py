"""The vehicle push's cell list (gcs_ptpf/core/separation.py, vehicle_push_loops): a uniform
(group, x, y) grid must find exactly the pairs the array form's sort-and-sweep finds, on a
swarm spread in two dimensions (where binning on x alone would look at whole columns)."""

from __future__ import annotations

import numpy as np

from gcs_ptpf.core.avoidance import AvoidanceParams, vehicle_constants
from gcs_ptpf.core.separation import vehicle_push_loops, vehicle_repulsion_kernel


def test_cell_list_equals_the_array_form_on_a_2d_lattice() -> None:
    rng = np.random.default_rng(5)
    side = 24
    gx, gy = np.meshgrid(np.arange(side), np.arange(side))
    P = np.stack([gx.ravel() * 2.2, gy.ravel() * 2.2, np.full(side * side, 3.0)], axis=1)
    n = P.shape[0]
    P += rng.normal(0, 0.4, (n, 3))
    P[17] = np.nan  # pairs with nothing
    P[300:310] += 500.0  # far-flung vehicles: coarser cells, still the same pairs
    Q = rng.normal(0, 1.0, (n, 3))
    D = rng.uniform(-3, 3, (n, 3))
    ids = np.arange(n)
    grp = (ids % 3 == 0).astype(np.int64)
    K3 = np.array([15.0, 10.0, 5.0])
    vc = vehicle_constants(AvoidanceParams(K3=K3))
    u_a, c_a = vehicle_repulsion_kernel(P, Q, ids, grp, P, Q, ids, grp, K3, vc, D, D)
    u_l, c_l = vehicle_push_loops(P, Q, ids, grp, P, Q, ids, grp, K3, vc, D, D)
    assert c_a.sum() > 500  # a dense swarm: many active pairs
    np.testing.assert_array_equal(c_l, c_a)
    np.testing.assert_allclose(u_l, u_a, rtol=1e-12, atol=1e-12)
