"""What the law acts on and what is sent: setpoint modes and delay compensation (kernels).

The law (15)-(19) is designed for the double integrator (1). A real vehicle answers a setpoint
after a dead time and a lag (:mod:`gcs_ptpf.response`), which the barrier's high local gain
cannot tolerate at 50 Hz. Two remedies, usable together (docs/setpoint-modes.md measures them):

* **Reference modes** (``velocity+accel``, ``position+velocity+accel``): the ground station
  integrates a per-vehicle reference state from the law's command, ``p_r+ = p_r + v_r h + u h^2/2``,
  ``v_r+ = v_r + u h`` (exact for the held command), and sends it with ``u`` as feed-forward. The
  law acts on the reference (an ideal double integrator, for which its sampled design holds) and
  the autopilot's own fast position/velocity loop keeps the vehicle on it. A *leash* ties the
  reference to the measured state (``|p_r - P| <= leash_p``, ``|v_r - Q| <= leash_v`` per axis)
  so that a vehicle that cannot follow (wind, saturation, the ground) is never left behind by a
  reference that runs away. In ``velocity+accel`` mode only the velocity is a reference; the law
  acts on the measured position.
* **Prediction** (any mode, used in ``accel``): the law acts on the state predicted over the
  response's dead time + lag ``tau`` from the commands already in flight (a Smith predictor on a
  pure-delay model of the response): ``P^ = P + Q tau + sum_j u_j wP_j``, ``Q^ = Q + sum_j u_j wQ_j``
  where ``u_j`` is the command sent ``j`` ticks ago and ``w`` the part of its (delayed) hold
  interval that still lies ahead (:func:`predictor_weights`).

A jerk limit ``|u_k - u_(k-1)| <= J h`` on the command (all modes) keeps the reference within
what the autopilot's own shaping (ArduCopter's PSC_JERK_XY) lets the vehicle follow.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.jit import kernel


def predictor_weights(tau: NDArray[np.float64], h: float, length: int) -> tuple[NDArray, NDArray]:
    """Weights ``(wP, wQ)`` (length, N, 3) of the last ``length`` commands in the prediction.

    Command ``j`` ticks old (j = 1 .. length) reaches the vehicle over ``[tau - j h, tau - (j-1) h)``
    relative to now; its part inside ``[0, tau)`` still moves the vehicle: ``wQ`` = that overlap,
    ``wP`` = the overlap's integral of ``(tau - s)``. ``tau`` is (N, 3).
    """
    t = np.asarray(tau, dtype=float)
    j = np.arange(1, length + 1, dtype=float).reshape(-1, 1, 1)
    a = np.maximum(0.0, t - j * h)
    b = np.minimum(t, t - (j - 1) * h)
    b = np.maximum(a, b)
    wQ = b - a
    wP = 0.5 * ((t - a) ** 2 - (t - b) ** 2)
    return np.ascontiguousarray(wP), np.ascontiguousarray(wQ)


def predictor_length(tau: NDArray[np.float64], h: float) -> int:
    """Commands the prediction needs: ``ceil(max tau / h) + 1`` (>= 1)."""
    return int(np.ceil(float(np.max(tau, initial=0.0)) / h + 1e-9)) + 1


@kernel
def law_inputs_kernel(
    mode: int, P: NDArray, Q: NDArray, Pr: NDArray, Vr: NDArray, leash_p: float, leash_v: float,
    predict: bool, ring: NDArray, wP: NDArray, wQ: NDArray, tau: NDArray,
    PL: NDArray, QL: NDArray,
) -> None:
    """The state the law acts on, written to ``PL``/``QL``; leashes ``Pr``/``Vr`` in place.

    ``mode`` 0 accel, 1 velocity+accel, 2 position+velocity+accel. With ``predict`` the measured
    state is first predicted over ``tau`` (N, 3) from ``ring`` (commands, newest first).
    """
    if predict:
        PL[:] = P + Q * tau
        QL[:] = Q.copy()
        for j in range(ring.shape[0]):
            PL += ring[j] * wP[j]
            QL += ring[j] * wQ[j]
    else:
        PL[:] = P
        QL[:] = Q
    if mode >= 1:
        Vr[:] = np.minimum(np.maximum(Vr, QL - leash_v), QL + leash_v)
        if mode == 2:
            Pr[:] = np.minimum(np.maximum(Pr, PL - leash_p), PL + leash_p)
            PL[:] = Pr
        QL[:] = Vr


@kernel
def commit_kernel(
    mode: int, u: NDArray, u_prev: NDArray, jerk_step: float, Pr: NDArray, Vr: NDArray, h: float,
    ring: NDArray, setp: NDArray,
) -> None:
    """Turn the law's command ``u`` into the setpoint to send, in place.

    Applies the jerk limit (``|u - u_prev| <= jerk_step`` per vehicle, norm), writes ``setp`` =
    (position, velocity, acceleration) at this tick, advances the reference over ``h`` under the
    held command, remembers the command for the predictor (``ring``, newest first) and in
    ``u_prev``. ``u`` is overwritten with the limited command.
    """
    if np.isfinite(jerk_step):
        du = u - u_prev
        n = np.sqrt((du * du).sum(axis=1))
        s = np.minimum(1.0, jerk_step / np.maximum(n, 1e-300))
        u[:] = u_prev + du * s.reshape(-1, 1)
    setp[2] = u
    if mode >= 1:
        setp[0] = Pr
        setp[1] = Vr
        Pr += Vr * h + u * (0.5 * h * h)
        Vr += u * h
    u_prev[:] = u
    if ring.shape[0] > 0:
        for j in range(ring.shape[0] - 1, 0, -1):
            ring[j] = ring[j - 1]
        ring[0] = u
