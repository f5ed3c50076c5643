"""Compiled kernels of the backstepping law, eqs. (29)-(33), for every joint at once.

:class:`hydro_controller.backstepping.BacksteppingController` calls pinocchio between them:
``errors`` gives what ABA and the RNEA derivatives need, ``control`` evaluates the rest. Arrays are
float64 in SI units; see the controller's docstring for the derivation of ``alpha2_dot``.
"""

from __future__ import annotations

import math

import numpy as np

from hydro_controller.rbfnn import advanced_weight, gaussian_node, projected_rate
from hydro_model.jit import compiled, inlined
from hydro_model.kernels import joint_force_terms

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
SCALAR_NAMES = ("ps", "pr", "beta", "dt", "inv_2b2_1", "inv_2b2_2", "anti_windup")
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
    out = np.empty((5, q.size))
    errors_into(q, v, x1d, x1d_dot, x1d_ddot, x1d_jerk, y_ddot, k1, k2, out)
    return out[0], out[1], out[2], out[3], out[4]


@inlined
def errors_into(q: np.ndarray, v: np.ndarray, x1d: np.ndarray, x1d_dot: np.ndarray, x1d_ddot: np.ndarray,
                x1d_jerk: np.ndarray, y_ddot: np.ndarray, k1: np.ndarray, k2: np.ndarray, out: np.ndarray
                ) -> None:  # pragma: no cover - compiled
    """:func:`errors` into the rows of ``out`` ``(5, n)``: ``z1``, ``z2``, ``a_ref``, ``z2_dot``, ``a_ref_dot``."""
    for i in range(q.size):
        z1 = q[i] - x1d[i]
        z1_dot = v[i] - x1d_dot[i]
        z2 = z1_dot + k1[i] * z1
        z1_ddot = y_ddot[i] - x1d_ddot[i]
        z2_dot = z1_ddot + k1[i] * z1_dot
        out[0, i] = z1
        out[1, i] = z2
        out[2, i] = x1d_ddot[i] - k1[i] * z1_dot - k2[i] * z2
        out[3, i] = z2_dot
        out[4, i] = x1d_jerk[i] - k1[i] * z1_ddot - k2[i] * z2_dot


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


@inlined
def control(vectors: Vectors, gains: np.ndarray, hydraulics: np.ndarray, scalars: np.ndarray,
            net1: NetworkArrays, net2: NetworkArrays, use_nn: bool, use_rise: bool, integrals: np.ndarray,
            signals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Eqs. (21)-(24), (30), (33): the valve command ``u`` (unsaturated) for one period, and ``hat Delta_t1``
    (:func:`control_into` into new arrays)."""
    out = np.empty((2, vectors[0].size))
    scratch = np.empty(3 * net1[0].shape[0] + 2 * net2[0].shape[0])
    control_into(vectors, gains, hydraulics, scalars, net1, net2, use_nn, use_rise, integrals, signals, scratch, out)
    return out[0], out[1]


@inlined
def control_into(vectors: Vectors, gains: np.ndarray, hydraulics: np.ndarray, scalars: np.ndarray,
                 net1: NetworkArrays, net2: NetworkArrays, use_nn: bool, use_rise: bool, integrals: np.ndarray,
                 signals: np.ndarray, scratch: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Eqs. (21)-(24), (30), (33): the valve command ``u`` (unsaturated) for one period into ``out[0]``,
    and ``hat Delta_t1`` into ``out[1]``; ``scratch`` holds ``3 H1 + 2 H2`` values (allocates nothing).

    Inputs are packed (named in :data:`VECTOR_NAMES`, :data:`GAIN_ROWS`,
    :data:`HYDRAULIC_ROWS`, :data:`SCALAR_NAMES`, :data:`NETWORK_NAMES`): a few tuples and tables cost
    numba's dispatcher less than one argument per array. ``use_nn`` switches the networks of eqs.
    (21)-(24), ``use_rise`` the integrals of eqs. (30), (33). ``integrals`` rows: ``alpha2s2`` (eq. 30)
    and ``u_s2`` (eq. 33); they and the weights ``W`` of both networks advance by ``dt`` in place
    (explicit Euler), after ``u`` is computed from the current values. With ``anti_windup`` (scalar,
    1.0 on) a joint whose ``u`` is beyond the valve's travel (``|u| >= 1``) does not take a step of
    an integral or of a network's weights that would drive ``u`` further beyond (conditional
    integration). ``signals`` is filled with the rows of :data:`SIGNAL_NAMES`.
    """
    q, v, p1, p2, xs, S, dS, y_ddot, z1, z2, z2_dot, tau_ref, tau_ref_dot = vectors
    ps, pr, beta, dt, inv_2b2_1, inv_2b2_2 = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    centres1, ranges1, W1, adaptation1 = net1
    centres2, ranges2, W2, adaptation2 = net2
    n = q.size
    H1, H2 = centres1.shape[0], centres2.shape[0]
    # scratch: one joint's network 1 activations, their rates and its weights' rates; network 2's
    h1, h1_dot, r1, h2, r2 = 0, H1, 2 * H1, 3 * H1, 3 * H1 + H2
    # each joint's law reads only its own entries, so one pass per joint does everything
    for i in range(n):
        krs = gains[3, i] + gains[5, i]  # kr1 + ks
        z2i = z2[i]
        # networks, eqs. (21)-(22), and the rate of network 1's estimate (jerk in chi_dot unknown: 0)
        d1_hat = 0.0
        d1_hat_dot = 0.0
        d2_hat = 0.0
        if use_nn:
            chi = (1.0, q[i], v[i], y_ddot[i])
            chi_dot = (0.0, v[i], y_ddot[i], 0.0)
            norm2 = 0.0
            for j in range(H1):
                sq = 0.0
                sd = 0.0
                for k in range(4):
                    diff = chi[k] / ranges1[i, k] - centres1[j, k]
                    sq += diff * diff
                    sd += diff * chi_dot[k] / ranges1[i, k]
                h, h_dot = gaussian_node(sq, sd, inv_2b2_1)
                scratch[h1 + j] = h
                scratch[h1_dot + j] = h_dot
                # eq. (24), tau_1 = h1 z2, through eq. (23)
                rate = projected_rate(W1[i, j], adaptation1[0, i] * (h * z2i), adaptation1[1, i])
                scratch[r1 + j] = rate
                norm2 += rate * rate
            _saturate(scratch, r1, H1, norm2, adaptation1[2, i])
            for j in range(H1):
                d1_hat += W1[i, j] * scratch[h1 + j]
            a = 0.0
            for j in range(H1):
                a += W1[i, j] * scratch[h1_dot + j]
            b = 0.0
            for j in range(H1):
                b += scratch[r1 + j] * scratch[h1 + j]
            d1_hat_dot = a + b
            for j in range(H2):
                diff = q[i] / ranges2[i, 0] - centres2[j, 0]
                h, _ = gaussian_node(diff * diff, 0.0, inv_2b2_2)
                scratch[h2 + j] = h
                d2_hat += W2[i, j] * h

        # eq. (30): alpha2 = S^-1 [tau_ref - hat Delta_t1 - (kr1 + ks) z2 + alpha2s2], and its rate
        alpha2s2 = integrals[0, i]
        u_s2 = integrals[1, i]
        alpha2 = (tau_ref[i] - d1_hat - krs * z2i + alpha2s2) / S[i]
        alpha2s2_dot = -(krs * gains[1, i] * z2i + gains[6, i] * _sign(z2i)) if use_rise else 0.0
        a_dot = tau_ref_dot[i] - d1_hat_dot - krs * z2_dot[i] + alpha2s2_dot
        alpha2_dot = (a_dot - alpha2 * dS[i] * v[i]) / S[i]

        # eq. (29) z3, eq. (33) u = f1^-1 (u_a + u_s1 + u_s2); the sign of the sum picks R1, R2
        A1, A2, V01, V02, kt, Ct = (hydraulics[0, i], hydraulics[1, i], hydraulics[2, i], hydraulics[3, i],
                                    hydraulics[4, i], hydraulics[5, i])
        z3 = A1 * p1[i] - A2 * p2[i] - alpha2
        _, f2, f3 = joint_force_terms(1.0, xs[i], S[i], v[i], p1[i], p2[i], A1, A2, V01, V02, kt, ps, pr, beta, Ct)
        total = f2 + f3 + alpha2_dot - d2_hat - (gains[4, i] + gains[2, i]) * z3 + u_s2
        f1, _, _ = joint_force_terms(total, xs[i], S[i], v[i], p1[i], p2[i], A1, A2, V01, V02, kt, ps, pr, beta, Ct)
        u = total / max(f1, 1e-12)
        out[0, i] = u
        out[1, i] = d1_hat

        # integrals and weights advance by one period. Anti-windup: where the valve saturates, not the
        # steps that push u further beyond it (a saturated valve through the plant's short safe holds
        # wound the integrals up until joint 1 ran away). With f1 > 0 and the gains >= 0, the sign of
        # du/d alpha2s2 is that of S, of du/d u_s2 +, of du/d hat Delta_t1 that of -S, of du/d hat Delta_t2 -
        beyond = 0.0
        if scalars[6] != 0.0 and abs(u) >= 1.0:
            beyond = 1.0 if u > 0.0 else -1.0
        if use_rise:
            step = dt * alpha2s2_dot
            if beyond == 0.0 or beyond * step * S[i] <= 0.0:
                integrals[0, i] = alpha2s2 + step
            step = -(dt * (gains[4, i] * gains[2, i] * z3 + gains[7, i] * _sign(z3)))
            if beyond == 0.0 or beyond * step <= 0.0:
                integrals[1, i] = u_s2 + step
        if use_nn:
            effect = 0.0  # the steps' change of hat Delta_t1
            for j in range(H1):
                new_weight = advanced_weight(W1[i, j], scratch[r1 + j], dt, adaptation1[1, i])
                effect += (new_weight - W1[i, j]) * scratch[h1 + j]
                scratch[r1 + j] = new_weight
            if beyond == 0.0 or beyond * effect * S[i] >= 0.0:
                for j in range(H1):
                    W1[i, j] = scratch[r1 + j]
            norm2 = 0.0
            for j in range(H2):
                # eq. (24), tau_2 = h2 z3
                rate = projected_rate(W2[i, j], adaptation2[0, i] * (scratch[h2 + j] * z3), adaptation2[1, i])
                scratch[r2 + j] = rate
                norm2 += rate * rate
            _saturate(scratch, r2, H2, norm2, adaptation2[2, i])
            effect = 0.0  # the steps' change of hat Delta_t2
            for j in range(H2):
                new_weight = advanced_weight(W2[i, j], scratch[r2 + j], dt, adaptation2[1, i])
                effect += (new_weight - W2[i, j]) * scratch[h2 + j]
                scratch[r2 + j] = new_weight
            if beyond == 0.0 or beyond * effect >= 0.0:
                for j in range(H2):
                    W2[i, j] = scratch[r2 + j]

        w1 = 0.0
        for j in range(H1):
            w1 += W1[i, j] * W1[i, j]
        w2 = 0.0
        for j in range(H2):
            w2 += W2[i, j] * W2[i, j]
        signals[0, i] = z1[i]
        signals[1, i] = z2i
        signals[2, i] = z3
        signals[3, i] = alpha2
        signals[4, i] = alpha2_dot
        signals[5, i] = d1_hat
        signals[6, i] = d2_hat
        signals[7, i] = math.sqrt(w1)
        signals[8, i] = math.sqrt(w2)
        signals[9, i] = integrals[0, i]
        signals[10, i] = integrals[1, i]
        signals[11, i] = y_ddot[i]
        signals[12, i] = u


@inlined
def _saturate(rates: np.ndarray, start: int, count: int, norm2: float, bound: float) -> None:  # pragma: no cover
    """``sat_M`` of eq. (23) in place: ``rates[start:start + count]`` scaled down to norm ``bound``."""
    norm = math.sqrt(norm2)
    if norm > bound:
        scale = bound / norm
        for j in range(count):
            rates[start + j] *= scale
