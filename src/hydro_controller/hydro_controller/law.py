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

#: The period's ``(n,)`` inputs of :func:`control`, in the order of its ``vectors`` tuple (SI units):
#: joint angle y [rad] and rate [rad/s], chamber pressures [Pa], x_s (eq. 11) [m, rad for a motor],
#: S(y) (eq. 13) [m, 1 for a motor], dS/dy [m/rad], the estimate of y_ddot [rad/s^2], z1 [rad],
#: z2 (eq. 29) [rad/s] and z2_dot [rad/s^2] (:func:`errors`), tau_ref = M a_ref + C y_dot + G (RNEA at
#: the a_ref of :func:`errors`) [N*m] and its rate d tau_ref/dt [N*m/s] (:func:`tau_ref_rate`).
VECTOR_NAMES = ("q", "v", "p1", "p2", "xs", "S", "dS", "y_ddot", "z1", "z2", "z2_dot", "tau_ref", "tau_ref_dot")
#: Rows of ``gains`` ``(8, n)``.
GAIN_ROWS = ("k1", "k2", "k3", "kr1", "kr2", "ks", "beta1", "beta2")
#: Rows of ``hydraulics`` ``(6, n)``, the nominal model: areas [m^2, m^3/rad], volumes at x_s = 0 [m^3],
#: valve flow gain [m^3/(s*sqrt(Pa))], leakage [m^3/(s*Pa)].
HYDRAULIC_ROWS = ("A1", "A2", "V01", "V02", "kt", "Ct")
#: Entries of ``scalars``: supply and return pressure [Pa], bulk modulus [Pa], control period [s], and
#: 1 / (2 b^2) of network 1 and network 2.
SCALAR_NAMES = ("ps", "pr", "beta", "dt", "inv_2b2_1", "inv_2b2_2")
#: One network's arrays, in the order of its tuple: centres ``(H, d)`` (normalised), input ranges
#: ``(n, d)``, weights ``W`` ``(n, H)`` (advanced in place) and ``adaptation`` ``(3, n)``, rows gamma,
#: weight bound and rate bound of eqs. (23)-(24).
NETWORK_NAMES = ("centres", "ranges", "W", "adaptation")

Vectors = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
NetworkArrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def network_arrays(centres: np.ndarray, ranges: np.ndarray, W: np.ndarray, gamma: np.ndarray, bound: np.ndarray,
                   rate_bound: np.ndarray) -> NetworkArrays:
    """One network's tuple for :func:`control` (``W`` by reference, so it advances in place)."""
    return centres, ranges, W, np.vstack([gamma, bound, rate_bound])


def hydraulic_table(A1: np.ndarray, A2: np.ndarray, V01: np.ndarray, V02: np.ndarray, kt: np.ndarray,
                    Ct: np.ndarray) -> np.ndarray:
    """The ``hydraulics`` table of :func:`control`, rows :data:`HYDRAULIC_ROWS`."""
    return np.ascontiguousarray(np.vstack([A1, A2, V01, V02, kt, Ct]), dtype=float)


@compiled
def errors(q: np.ndarray, v: np.ndarray, x1d: np.ndarray, x1d_dot: np.ndarray, x1d_ddot: np.ndarray,
           x1d_jerk: np.ndarray, y_ddot: np.ndarray, k1: np.ndarray, k2: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Eq. (29): ``z1``, ``z2 = z1_dot + k1 z1``, ``a_ref = x1d_ddot - k1 z1_dot - k2 z2`` [rad/s^2], and
    the rates with the estimate ``y_ddot``: ``z2_dot = z1_ddot + k1 z1_dot`` and ``a_ref_dot = x1d_jerk
    - k1 z1_ddot - k2 z2_dot`` [rad/s^3], ``z1_ddot = y_ddot - x1d_ddot`` (docs/model.md, ``alpha2_dot``)."""
    z1 = q - x1d
    z1_dot = v - x1d_dot
    z2 = z1_dot + k1 * z1
    z1_ddot = y_ddot - x1d_ddot
    z2_dot = z1_ddot + k1 * z1_dot
    return z1, z2, x1d_ddot - k1 * z1_dot - k2 * z2, z2_dot, x1d_jerk - k1 * z1_ddot - k2 * z2_dot


@compiled
def _sym(M: np.ndarray, i: int, j: int) -> float:  # pragma: no cover - compiled
    # pinocchio fills only the upper triangle of M
    m: float = M[i, j] if i <= j else M[j, i]
    return m


@compiled
def tau_ref_rate(dtau_dq: np.ndarray, dtau_dv: np.ndarray, M: np.ndarray, v: np.ndarray, y_ddot: np.ndarray,
                 a_ref_dot: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``d tau_ref/dt = dtau/dq y_dot + dtau/dv y_ddot + M a_ref_dot`` [N*m/s] from the RNEA
    derivatives at ``a_ref`` (pinocchio's, ``M`` upper triangle filled): the reference path. The
    compiled path takes the same directional derivative in one tangent pass
    (:func:`hydro_model.chain.rnea_into`)."""
    n = v.size
    out = np.empty(n)
    for i in range(n):
        rate = 0.0
        for j in range(n):
            rate += dtau_dq[i, j] * v[j] + dtau_dv[i, j] * y_ddot[j] + _sym(M, i, j) * a_ref_dot[j]
        out[i] = rate
    return out


@compiled
def _dot(a: np.ndarray, b: np.ndarray) -> float:  # pragma: no cover - compiled
    # a loop, not np.dot: numba's np.dot calls BLAS through scipy, whose import alone costs more
    # than a compiled 40 s run's budget, for vectors of a few dozen entries
    s = 0.0
    for j in range(a.size):
        s += a[j] * b[j]
    return s


@compiled
def _sign(x: float) -> float:  # pragma: no cover - compiled
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@compiled
def control(vectors: Vectors, gains: np.ndarray, hydraulics: np.ndarray, scalars: np.ndarray,
            net1: NetworkArrays, net2: NetworkArrays, use_nn: bool, use_rise: bool, integrals: np.ndarray,
            signals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Eqs. (21)-(24), (30), (33): the valve command ``u`` (unsaturated) for one period, and ``hat Delta_t1``.

    Inputs are packed (named in :data:`VECTOR_NAMES`, :data:`GAIN_ROWS`,
    :data:`HYDRAULIC_ROWS`, :data:`SCALAR_NAMES`, :data:`NETWORK_NAMES`): a few tuples and tables cost
    numba's dispatcher less than one argument per array. ``use_nn`` switches the networks of eqs.
    (21)-(24), ``use_rise`` the integrals of eqs. (30), (33). ``integrals`` rows: ``alpha2s2`` (eq. 30)
    and ``u_s2`` (eq. 33); they and the weights ``W`` of both networks advance by ``dt`` in place
    (explicit Euler), after ``u`` is computed from the current values. ``signals`` is filled with the
    rows of :data:`SIGNAL_NAMES`.
    """
    q, v, p1, p2, xs, S, dS, y_ddot, z1, z2, z2_dot, tau_ref, tau_ref_dot = vectors
    A1, A2, V01, V02, kt, Ct = (hydraulics[0], hydraulics[1], hydraulics[2], hydraulics[3], hydraulics[4],
                                hydraulics[5])
    ps, pr, beta, dt, inv_2b2_1, inv_2b2_2 = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    centres1, ranges1, W1, adaptation1 = net1
    gamma1, bound1, rate_bound1 = adaptation1[0], adaptation1[1], adaptation1[2]
    centres2, ranges2, W2, adaptation2 = net2
    gamma2, bound2, rate_bound2 = adaptation2[0], adaptation2[1], adaptation2[2]
    n = q.size
    k2, k3, kr1, kr2, ks, beta1, beta2 = gains[1], gains[2], gains[3], gains[4], gains[5], gains[6], gains[7]
    krs = kr1 + ks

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
            d1_hat[i] = _dot(W1[i], h1[i])
            d1_hat_dot[i] = _dot(W1[i], h1_dot[i]) + _dot(W1_dot[i], h1[i])
            d2_hat[i] = _dot(W2[i], h2[i])

    # eq. (30): alpha2 = S^-1 [tau_ref - hat Delta_t1 - (kr1 + ks) z2 + alpha2s2], and its rate
    alpha2s2 = integrals[0]
    u_s2 = integrals[1]
    alpha2 = np.empty(n)
    alpha2_dot = np.empty(n)
    alpha2s2_dot = np.zeros(n)
    for i in range(n):
        a = tau_ref[i] - d1_hat[i] - krs[i] * z2[i] + alpha2s2[i]
        alpha2[i] = a / S[i]
        if use_rise:
            alpha2s2_dot[i] = -(krs[i] * k2[i] * z2[i] + beta1[i] * _sign(z2[i]))
        a_dot = tau_ref_dot[i] - d1_hat_dot[i] - krs[i] * z2_dot[i] + alpha2s2_dot[i]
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
        signals[7, i] = math.sqrt(_dot(W1[i], W1[i]))
        signals[8, i] = math.sqrt(_dot(W2[i], W2[i]))
        signals[9, i] = alpha2s2[i]
        signals[10, i] = u_s2[i]
        signals[11, i] = y_ddot[i]
        signals[12, i] = u[i]
    return u, d1_hat
