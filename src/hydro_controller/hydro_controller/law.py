"""Compiled kernels of the backstepping law, eqs. (29)-(33), for every joint at once.

:class:`hydro_controller.backstepping.BacksteppingController` calls pinocchio between them:
``errors`` gives what ABA and the RNEA derivatives need, ``control`` evaluates the rest. Arrays are
float64 in SI units; see the controller's docstring for the derivation of ``alpha2_dot``.
"""

from __future__ import annotations

import math

import numpy as np

from hydro_controller.rbfnn import adaptive_rate, gaussian_activations, integrate_weights
from hydro_model.jit import compiled
from hydro_model.kernels import force_dynamics_terms

#: Rows of the ``signals`` array ``control`` fills, in order.
SIGNAL_NAMES = ("z1", "z2", "z3", "alpha2", "alpha2_dot", "delta_t1_hat", "delta_t2_hat", "w1_norm", "w2_norm",
                "alpha2s2", "u_s2", "y_ddot_hat", "u_unsaturated")


@compiled
def errors(q: np.ndarray, v: np.ndarray, x1d: np.ndarray, x1d_dot: np.ndarray, x1d_ddot: np.ndarray, k1: np.ndarray,
           k2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Eq. (29): ``z1``, ``z1_dot``, ``z2``, and ``a_ref = x1d_ddot - k1 z1_dot - k2 z2`` [rad/s^2]."""
    z1 = q - x1d
    z1_dot = v - x1d_dot
    z2 = z1_dot + k1 * z1
    return z1, z1_dot, z2, x1d_ddot - k1 * z1_dot - k2 * z2


@compiled
def _sym(M: np.ndarray, i: int, j: int) -> float:  # pragma: no cover - compiled
    # pinocchio fills only the upper triangle of M
    m: float = M[i, j] if i <= j else M[j, i]
    return m


@compiled
def _sign(x: float) -> float:  # pragma: no cover - compiled
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@compiled
def control(q: np.ndarray, v: np.ndarray, p1: np.ndarray, p2: np.ndarray, xs: np.ndarray, S: np.ndarray,
            dS: np.ndarray, y_ddot: np.ndarray, z1: np.ndarray, z1_dot: np.ndarray, z2: np.ndarray,
            x1d_ddot: np.ndarray, x1d_jerk: np.ndarray, tau_ref: np.ndarray, dtau_dq: np.ndarray,
            dtau_dv: np.ndarray, M: np.ndarray,
            gains: np.ndarray, A1: np.ndarray, A2: np.ndarray, V01: np.ndarray, V02: np.ndarray, kt: np.ndarray,
            ps: float, pr: float, beta: float, Ct: np.ndarray, use_nn: bool, use_rise: bool, dt: float,
            centres1: np.ndarray, ranges1: np.ndarray, inv_2b2_1: float, W1: np.ndarray, gamma1: np.ndarray,
            bound1: np.ndarray, rate_bound1: np.ndarray,
            centres2: np.ndarray, ranges2: np.ndarray, inv_2b2_2: float, W2: np.ndarray, gamma2: np.ndarray,
            bound2: np.ndarray, rate_bound2: np.ndarray,
            integrals: np.ndarray, signals: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Eqs. (21)-(24), (30), (33): the valve command ``u`` (unsaturated) for one period.

    ``gains`` rows: k1, k2, k3, kr1, kr2, ks, beta1, beta2. ``integrals`` rows: ``alpha2s2``
    (eq. 30) and ``u_s2`` (eq. 33); they and the weights ``W1``, ``W2`` advance by ``dt`` in
    place (explicit Euler), after ``u`` is computed from the current values. ``signals`` is
    filled with the rows of :data:`SIGNAL_NAMES`.
    """
    n = q.size
    k1, k2, k3, kr1, kr2, ks, beta1, beta2 = (gains[0], gains[1], gains[2], gains[3], gains[4], gains[5],
                                              gains[6], gains[7])
    krs = kr1 + ks
    z1_ddot = y_ddot - x1d_ddot
    z2_dot = z1_ddot + k1 * z1_dot

    # networks, eqs. (21)-(22), and the rate of network 1's estimate (jerk in chi_dot unknown: 0)
    d1_hat = np.zeros(n)
    d1_hat_dot = np.zeros(n)
    d2_hat = np.zeros(n)
    if use_nn:
        chi = np.empty((n, 4))
        chi_dot = np.zeros((n, 4))
        for i in range(n):
            chi[i, 0] = 1.0
            chi[i, 1] = q[i]
            chi[i, 2] = v[i]
            chi[i, 3] = y_ddot[i]
            chi_dot[i, 1] = v[i]
            chi_dot[i, 2] = y_ddot[i]
        h1, h1_dot = gaussian_activations(chi, chi_dot, centres1, ranges1, inv_2b2_1)
        qcol = q.reshape((n, 1))
        h2, _ = gaussian_activations(qcol, np.zeros((n, 1)), centres2, ranges2, inv_2b2_2)
        W1_dot = adaptive_rate(W1, h1 * z2.reshape((n, 1)), gamma1, bound1, rate_bound1)  # eq. (24), tau_1
        for i in range(n):
            d1_hat[i] = np.dot(W1[i], h1[i])
            d1_hat_dot[i] = np.dot(W1[i], h1_dot[i]) + np.dot(W1_dot[i], h1[i])
            d2_hat[i] = np.dot(W2[i], h2[i])

    # eq. (30): alpha2 = S^-1 [tau_ref - hat Delta_t1 - (kr1 + ks) z2 + alpha2s2], and its rate
    alpha2s2 = integrals[0]
    u_s2 = integrals[1]
    a_ref_dot = x1d_jerk - k1 * z1_ddot - k2 * z2_dot
    alpha2 = np.empty(n)
    alpha2_dot = np.empty(n)
    alpha2s2_dot = np.zeros(n)
    for i in range(n):
        a = tau_ref[i] - d1_hat[i] - krs[i] * z2[i] + alpha2s2[i]
        alpha2[i] = a / S[i]
        if use_rise:
            alpha2s2_dot[i] = -(krs[i] * k2[i] * z2[i] + beta1[i] * _sign(z2[i]))
        tau_ref_dot = 0.0
        for j in range(n):
            tau_ref_dot += dtau_dq[i, j] * v[j] + dtau_dv[i, j] * y_ddot[j] + _sym(M, i, j) * a_ref_dot[j]
        a_dot = tau_ref_dot - d1_hat_dot[i] - krs[i] * z2_dot[i] + alpha2s2_dot[i]
        alpha2_dot[i] = (a_dot - alpha2[i] * dS[i] * v[i]) / S[i]

    # eq. (29) z3, eq. (33) u = f1^-1 (u_a + u_s1 + u_s2); the sign of the sum picks R1, R2
    x3 = A1 * p1 - A2 * p2
    z3 = x3 - alpha2
    _, f2, f3 = force_dynamics_terms(np.ones(n), xs, S, v, p1, p2, A1, A2, V01, V02, kt, ps, pr, beta, Ct)
    total = f2 + f3 + alpha2_dot - d2_hat - (kr2 + k3) * z3 + u_s2
    f1, _, _ = force_dynamics_terms(total, xs, S, v, p1, p2, A1, A2, V01, V02, kt, ps, pr, beta, Ct)
    u = np.empty(n)
    for i in range(n):
        u[i] = total[i] / max(f1[i], 1e-12)

    # integrals and weights advance by one period
    if use_rise:
        for i in range(n):
            alpha2s2[i] += dt * alpha2s2_dot[i]
            u_s2[i] -= dt * (kr2[i] * k3[i] * z3[i] + beta2[i] * _sign(z3[i]))
    if use_nn:
        integrate_weights(W1, W1_dot, dt, bound1)
        W2_dot = adaptive_rate(W2, h2 * z3.reshape((n, 1)), gamma2, bound2, rate_bound2)  # eq. (24), tau_2
        integrate_weights(W2, W2_dot, dt, bound2)

    for i in range(n):
        signals[0, i] = z1[i]
        signals[1, i] = z2[i]
        signals[2, i] = z3[i]
        signals[3, i] = alpha2[i]
        signals[4, i] = alpha2_dot[i]
        signals[5, i] = d1_hat[i]
        signals[6, i] = d2_hat[i]
        signals[7, i] = math.sqrt(np.dot(W1[i], W1[i]))
        signals[8, i] = math.sqrt(np.dot(W2[i], W2[i]))
        signals[9, i] = alpha2s2[i]
        signals[10, i] = u_s2[i]
        signals[11, i] = y_ddot[i]
        signals[12, i] = u[i]
    return u, d1_hat
