"""Compiled rigid-body dynamics of a serial chain of revolute joints, for the fast simulation path.

:class:`~hydro_model.rigid_body.RigidBodyModel` (pinocchio, from the URDF) stays the reference:
:class:`SerialChain` takes the joint placements, axes and body inertias (payload included) of the
URDF as :mod:`hydro_model.urdf` reads it (the tests check it against pinocchio's model), and the
kernels below evaluate eq. (1) from them without leaving machine code, so a whole control period
can run compiled. The tests check every kernel against pinocchio
to 1e-12.

One kernel does the work: :func:`rnea_tangents` is the recursive Newton-Euler algorithm
(``tau = M(q) a + C(q, v) v + G(q)``) carried forward together with ``K`` tangent directions
``(dq, dv, da)`` (forward-mode differentiation, exact up to rounding). With ``da`` the unit
vectors the tangents are the columns of ``M``; with ``dq`` or ``dv`` the unit vectors they are
the RNEA derivatives the controller needs for ``alpha2_dot``; :func:`forward_dynamics` solves
``M a = tau - C v - G`` by Cholesky.

Conventions: motion vectors ``(angular, linear)`` at each body frame's origin, in body
coordinates; body ``i`` hangs from body ``i - 1`` (the base for ``i = 0``) at the fixed placement
``(R_i, p_i)`` followed by a rotation ``q_i`` about the unit axis ``a_i`` of the joint frame.
"""

from __future__ import annotations

import math

import numpy as np

from hydro_model.jit import compiled
from hydro_model.rigid_body import RigidBodyModel, pin
from hydro_model.urdf import GRAVITY


class UnsupportedModelError(ValueError):
    """The model is not a serial chain of revolute joints the compiled kernels handle."""


class SerialChain:
    """The kinematic and inertial parameters of a :class:`RigidBodyModel`, packed for the kernels
    (from :attr:`RigidBodyModel.chain`, the URDF as :mod:`hydro_model.urdf` reads it: no pinocchio).

    Arrays (``n`` joints): ``rotation`` ``(n, 3, 3)`` and ``translation`` ``(n, 3)`` [m] of each joint
    placement in its parent's frame, ``axis`` ``(n, 3)``, ``mass`` ``(n,)`` [kg], ``com`` ``(n, 3)``
    [m] and ``inertia`` ``(n, 3, 3)`` [kg*m^2] about the centre of mass, ``gravity`` ``(3,)`` [m/s^2]
    in the base frame. Raises :class:`UnsupportedModelError` for anything but a serial chain of
    revolute joints.
    """

    def __init__(self, rigid_body: RigidBodyModel) -> None:
        chain = rigid_body.chain
        if chain is None:
            raise UnsupportedModelError(f"{rigid_body.urdf_path} is not a serial chain of revolute joints")
        n = len(chain.joint_names)
        self.n = n
        self.rotation = np.ascontiguousarray(chain.rotation, dtype=float)
        self.translation = np.ascontiguousarray(chain.translation, dtype=float)
        self.axis = np.ascontiguousarray(chain.axis, dtype=float)
        self.mass = np.array([b.mass for b in chain.bodies], dtype=float)
        self.com = np.array([b.com for b in chain.bodies], dtype=float).reshape(n, 3)
        self.inertia = np.array([b.inertia for b in chain.bodies], dtype=float).reshape(n, 3, 3)
        self.gravity = np.array(GRAVITY, dtype=float)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The arguments every kernel takes after the state, in order."""
        return self.rotation, self.translation, self.axis, self.mass, self.com, self.inertia, self.gravity


def chain_of(rigid_body: RigidBodyModel) -> SerialChain | None:
    """The :class:`SerialChain` of a model, or ``None`` when the kernels cannot handle it."""
    try:
        return SerialChain(rigid_body)
    except UnsupportedModelError:
        return None


# 3-vectors are tuples inside the kernels: numba keeps them in registers (no allocation per operation)
@compiled
def _cross(a: tuple[float, float, float], b: tuple[float, float, float]
           ) -> tuple[float, float, float]:  # pragma: no cover - compiled
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@compiled
def _add(a: tuple[float, float, float], b: tuple[float, float, float]
         ) -> tuple[float, float, float]:  # pragma: no cover - compiled
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@compiled
def _axpy(s: float, a: tuple[float, float, float], b: tuple[float, float, float]
          ) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """``s a + b``."""
    return (s * a[0] + b[0], s * a[1] + b[1], s * a[2] + b[2])


@compiled
def _get(x: np.ndarray, i: int) -> tuple[float, float, float]:  # pragma: no cover - compiled
    return (x[i, 0], x[i, 1], x[i, 2])


@compiled
def _get3(x: np.ndarray, k: int, i: int) -> tuple[float, float, float]:  # pragma: no cover - compiled
    return (x[k, i, 0], x[k, i, 1], x[k, i, 2])


@compiled
def _put3(x: np.ndarray, k: int, i: int, a: tuple[float, float, float]) -> None:  # pragma: no cover - compiled
    x[k, i, 0] = a[0]
    x[k, i, 1] = a[1]
    x[k, i, 2] = a[2]


@compiled
def _rot_t(R: np.ndarray, i: int, x: tuple[float, float, float]
           ) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """``R[i]^T x``."""
    return (R[i, 0, 0] * x[0] + R[i, 1, 0] * x[1] + R[i, 2, 0] * x[2],
            R[i, 0, 1] * x[0] + R[i, 1, 1] * x[1] + R[i, 2, 1] * x[2],
            R[i, 0, 2] * x[0] + R[i, 1, 2] * x[1] + R[i, 2, 2] * x[2])


@compiled
def _rot(R: np.ndarray, i: int, x: tuple[float, float, float]
         ) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """``R[i] x``."""
    return (R[i, 0, 0] * x[0] + R[i, 0, 1] * x[1] + R[i, 0, 2] * x[2],
            R[i, 1, 0] * x[0] + R[i, 1, 1] * x[1] + R[i, 1, 2] * x[2],
            R[i, 2, 0] * x[0] + R[i, 2, 1] * x[1] + R[i, 2, 2] * x[2])


@compiled
def _joint_rotations(rotation: np.ndarray, axis: np.ndarray, q: np.ndarray, out: np.ndarray, Rq: np.ndarray
                     ) -> None:  # pragma: no cover - compiled
    """``out[i] = rotation[i] Rot(axis[i], q[i])`` for every joint (Rodrigues); ``Rq`` is scratch."""
    n = q.size
    for i in range(n):
        c, s = math.cos(q[i]), math.sin(q[i])
        x, y, z = axis[i, 0], axis[i, 1], axis[i, 2]
        t = 1.0 - c
        Rq[0, 0] = c + x * x * t
        Rq[0, 1] = x * y * t - z * s
        Rq[0, 2] = x * z * t + y * s
        Rq[1, 0] = y * x * t + z * s
        Rq[1, 1] = c + y * y * t
        Rq[1, 2] = y * z * t - x * s
        Rq[2, 0] = z * x * t - y * s
        Rq[2, 1] = z * y * t + x * s
        Rq[2, 2] = c + z * z * t
        for r in range(3):
            for col in range(3):
                out[i, r, col] = (rotation[i, r, 0] * Rq[0, col] + rotation[i, r, 1] * Rq[1, col]
                                  + rotation[i, r, 2] * Rq[2, col])


@compiled
def _inertia_times(m: float, c: tuple[float, float, float], Ic: np.ndarray, i: int, w: tuple[float, float, float],
                   v: tuple[float, float, float]
                   ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:  # pragma: no cover
    """Spatial inertia of body ``i`` (mass ``m``, centre ``c``, inertia ``Ic[i]`` about it) times the
    motion ``(w, v)``: the momentum ``(angular about the origin, linear)``."""
    lin = _axpy(m, _add(v, _cross(w, c)), (0.0, 0.0, 0.0))
    Iw = (Ic[i, 0, 0] * w[0] + Ic[i, 0, 1] * w[1] + Ic[i, 0, 2] * w[2],
          Ic[i, 1, 0] * w[0] + Ic[i, 1, 1] * w[1] + Ic[i, 1, 2] * w[2],
          Ic[i, 2, 0] * w[0] + Ic[i, 2, 1] * w[1] + Ic[i, 2, 2] * w[2])
    return _add(Iw, _cross(c, lin)), lin


@compiled
def rnea_tangents(q: np.ndarray, v: np.ndarray, a: np.ndarray, dq: np.ndarray, dv: np.ndarray, da: np.ndarray,
                  rotation: np.ndarray, translation: np.ndarray, axis: np.ndarray, mass: np.ndarray, com: np.ndarray,
                  inertia: np.ndarray, gravity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """Eq. (1) by RNEA, ``tau = M(q) a + C(q, v) v + G(q)`` [N*m], and its derivatives along the
    ``K`` directions ``(dq[k], dv[k], da[k])`` (each ``(K, n)``): returns ``tau`` ``(n,)`` and
    ``dtau`` ``(K, n)``."""
    n = q.size
    K = dq.shape[0]
    tau = np.empty(n)
    dtau = np.empty((K, n))
    rnea_tangents_into(q, v, a, dq, dv, da, rotation, translation, axis, mass, com, inertia, gravity,
                       np.empty((6, K + 1, n, 3)), np.empty((n, 3, 3)), np.empty((3, 3)), tau, dtau)
    return tau, dtau


@compiled
def rnea_tangents_into(q: np.ndarray, v: np.ndarray, a: np.ndarray, dq: np.ndarray, dv: np.ndarray, da: np.ndarray,
                       rotation: np.ndarray, translation: np.ndarray, axis: np.ndarray, mass: np.ndarray,
                       com: np.ndarray, inertia: np.ndarray, gravity: np.ndarray, work: np.ndarray, Rs: np.ndarray,
                       Rq: np.ndarray, tau: np.ndarray, dtau: np.ndarray, accel_only: bool = False
                       ) -> None:  # pragma: no cover - compiled
    """:func:`rnea_tangents` into ``tau``, ``dtau``, with scratch ``work`` ``(6, K + 1, n, 3)``,
    ``Rs`` ``(n, 3, 3)`` and ``Rq`` ``(3, 3)`` (allocates nothing). ``accel_only`` promises that
    ``dq`` and ``dv`` are zero (the columns of ``M``), which skips the terms they would bring."""
    n = q.size
    K = dq.shape[0]
    # index 0 of the tangent axis holds the values, 1 .. K the tangents
    w, vl, aw, al, fw, fl = work[0], work[1], work[2], work[3], work[4], work[5]
    _joint_rotations(rotation, axis, q, Rs, Rq)
    zero = (0.0, 0.0, 0.0)
    for i in range(n):
        r = _get(translation, i)
        ax = _get(axis, i)
        c = _get(com, i)
        m = mass[i]
        if i == 0:
            # the base accelerates upwards instead of gravity acting on every body
            pw, pv, paw, pal = zero, zero, zero, (-gravity[0], -gravity[1], -gravity[2])
        else:
            pw, pv, paw, pal = _get3(w, 0, i - 1), _get3(vl, 0, i - 1), _get3(aw, 0, i - 1), _get3(al, 0, i - 1)
        ww = _rot_t(Rs, i, pw)
        vv = _rot_t(Rs, i, _add(pv, _cross(pw, r)))
        aa = _rot_t(Rs, i, paw)
        bb = _rot_t(Rs, i, _add(pal, _cross(paw, r)))
        s = _axpy(v[i], ax, zero)  # joint velocity: motion subspace times q_dot
        wi = _add(ww, s)
        vi = vv
        awi = _add(_axpy(a[i], ax, aa), _cross(wi, s))
        ali = _add(bb, _cross(vi, s))
        hw, hl = _inertia_times(m, c, inertia, i, wi, vi)
        gw, gl = _inertia_times(m, c, inertia, i, awi, ali)
        _put3(w, 0, i, wi)
        _put3(vl, 0, i, vi)
        _put3(aw, 0, i, awi)
        _put3(al, 0, i, ali)
        _put3(fw, 0, i, _add(_add(gw, _cross(wi, hw)), _cross(vi, hl)))
        _put3(fl, 0, i, _add(gl, _cross(wi, hl)))
        for k in range(1, K + 1):
            if i == 0:
                tpw, tpv, tpaw, tpal = zero, zero, zero, zero
            else:
                tpw, tpv = _get3(w, k, i - 1), _get3(vl, k, i - 1)
                tpaw, tpal = _get3(aw, k, i - 1), _get3(al, k, i - 1)
            if accel_only:
                # with dq = dv = 0 the velocities have no tangent: only the accelerations carry da
                tawi = _axpy(da[k - 1, i], ax, _rot_t(Rs, i, tpaw))
                tali = _rot_t(Rs, i, _add(tpal, _cross(tpaw, r)))
                tgw, tgl = _inertia_times(m, c, inertia, i, tawi, tali)
                _put3(w, k, i, zero)
                _put3(vl, k, i, zero)
                _put3(aw, k, i, tawi)
                _put3(al, k, i, tali)
                _put3(fw, k, i, tgw)
                _put3(fl, k, i, tgl)
                continue
            # d(R^T x) = R^T dx - dq (axis x R^T x)
            dqi = -dq[k - 1, i]
            ts = _axpy(dv[k - 1, i], ax, zero)
            twi = _add(_axpy(dqi, _cross(ax, ww), _rot_t(Rs, i, tpw)), ts)
            tvi = _axpy(dqi, _cross(ax, vv), _rot_t(Rs, i, _add(tpv, _cross(tpw, r))))
            tawi = _add(_add(_axpy(dqi, _cross(ax, aa), _rot_t(Rs, i, tpaw)), _axpy(da[k - 1, i], ax, zero)),
                        _add(_cross(twi, s), _cross(wi, ts)))
            tali = _add(_axpy(dqi, _cross(ax, bb), _rot_t(Rs, i, _add(tpal, _cross(tpaw, r)))),
                        _add(_cross(tvi, s), _cross(vi, ts)))
            thw, thl = _inertia_times(m, c, inertia, i, twi, tvi)
            tgw, tgl = _inertia_times(m, c, inertia, i, tawi, tali)
            _put3(w, k, i, twi)
            _put3(vl, k, i, tvi)
            _put3(aw, k, i, tawi)
            _put3(al, k, i, tali)
            _put3(fw, k, i, _add(_add(_add(tgw, _cross(twi, hw)), _add(_cross(wi, thw), _cross(tvi, hl))),
                                 _cross(vi, thl)))
            _put3(fl, k, i, _add(_add(tgl, _cross(twi, hl)), _cross(wi, thl)))
    for i in range(n - 1, -1, -1):
        ax = _get(axis, i)
        for k in range(K + 1):
            t = ax[0] * fw[k, i, 0] + ax[1] * fw[k, i, 1] + ax[2] * fw[k, i, 2]
            if k == 0:
                tau[i] = t
            else:
                dtau[k - 1, i] = t
        if i == 0:
            continue
        r = _get(translation, i)
        f_w = _get3(fw, 0, i)
        f_l = _get3(fl, 0, i)
        for k in range(K + 1):
            tw_, tl_ = _get3(fw, k, i), _get3(fl, k, i)
            if k > 0 and not accel_only:
                # d(R x) = R dx + dq R (axis x x)
                dqi = dq[k - 1, i]
                tw_ = _axpy(dqi, _cross(ax, f_w), tw_)
                tl_ = _axpy(dqi, _cross(ax, f_l), tl_)
            Rl = _rot(Rs, i, tl_)
            Rw = _add(_rot(Rs, i, tw_), _cross(r, Rl))
            _put3(fl, k, i - 1, _add(_get3(fl, k, i - 1), Rl))
            _put3(fw, k, i - 1, _add(_get3(fw, k, i - 1), Rw))


@compiled
def rnea_derivatives(q: np.ndarray, v: np.ndarray, a: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                     axis: np.ndarray, mass: np.ndarray, com: np.ndarray, inertia: np.ndarray, gravity: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """``tau``, ``dtau/dq``, ``dtau/dv`` and ``M`` (full, symmetric) at ``(q, v, a)``: what
    pinocchio's ``computeRNEADerivatives`` gives, from one pass of :func:`rnea_tangents`."""
    n = q.size
    eye = np.eye(n)
    zeros = np.zeros((n, n))
    dq = np.concatenate((eye, zeros, zeros))
    dv = np.concatenate((zeros, eye, zeros))
    da = np.concatenate((zeros, zeros, eye))
    tau, dtau = rnea_tangents(q, v, a, dq, dv, da, rotation, translation, axis, mass, com, inertia, gravity)
    return tau, dtau[:n].T.copy(), dtau[n:2 * n].T.copy(), dtau[2 * n:].T.copy()


@compiled
def forward_dynamics(q: np.ndarray, v: np.ndarray, tau: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                     axis: np.ndarray, mass: np.ndarray, com: np.ndarray, inertia: np.ndarray, gravity: np.ndarray
                     ) -> np.ndarray:  # pragma: no cover - compiled
    """``a = M^-1 (tau - C v - G)`` [rad/s^2] (what pinocchio's ABA gives), by Cholesky of ``M``."""
    out = np.empty(q.size)
    forward_dynamics_into(q, v, tau, rotation, translation, axis, mass, com, inertia, gravity,
                          dynamics_workspace(q.size), out)
    return out


@compiled
def dynamics_workspace(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                        np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Scratch arrays of :func:`forward_dynamics_into` for ``n`` joints (make once, reuse)."""
    return (np.empty((6, n + 1, n, 3)), np.empty((n, 3, 3)), np.empty((3, 3)), np.zeros((n, n)), np.eye(n),
            np.zeros(n), np.empty(n), np.empty((n, n)))


@compiled
def forward_dynamics_into(q: np.ndarray, v: np.ndarray, tau: np.ndarray, rotation: np.ndarray,
                          translation: np.ndarray, axis: np.ndarray, mass: np.ndarray, com: np.ndarray,
                          inertia: np.ndarray, gravity: np.ndarray,
                          ws: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                    np.ndarray, np.ndarray], out: np.ndarray) -> None:  # pragma: no cover - compiled
    """:func:`forward_dynamics` into ``out`` with the scratch of :func:`dynamics_workspace`."""
    n = q.size
    work, Rs, Rq, zeros, eye, zero_a, bias, M = ws
    rnea_tangents_into(q, v, zero_a, zeros, zeros, eye, rotation, translation, axis, mass, com, inertia, gravity,
                       work, Rs, Rq, bias, M, True)  # M's rows are its columns: it is symmetric
    # Cholesky M = L L^T in place (lower triangle), then the two triangular solves
    L = M
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    for i in range(n):
        s = tau[i] - bias[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


def gravity_torque(chain: SerialChain, q: np.ndarray) -> np.ndarray:
    """``G(q)`` [N*m] by the kernels (what pinocchio's ``computeGeneralizedGravity`` gives)."""
    zero = np.zeros(chain.n)
    none = np.zeros((0, chain.n))
    tau, _ = rnea_tangents(np.ascontiguousarray(q, dtype=float), zero, zero, none, none, none, *chain.arrays())
    return tau


def mass_matrix(chain: SerialChain, q: np.ndarray) -> np.ndarray:
    """``M(q)`` [kg*m^2], full, by the kernels (what pinocchio's CRBA gives): the tangents along the
    unit accelerations are its columns (the same kernel as :func:`gravity_torque`, one compilation)."""
    n = chain.n
    zero, zeros = np.zeros(n), np.zeros((n, n))
    _, columns = rnea_tangents(np.ascontiguousarray(q, dtype=float), zero, zero, zeros, zeros, np.eye(n),
                               *chain.arrays())
    M: np.ndarray = columns.T.copy()
    return M


def check_against_pinocchio(rigid_body: RigidBodyModel, chain: SerialChain, q: np.ndarray, v: np.ndarray,
                            a: np.ndarray) -> float:
    """Largest relative difference of the kernels to pinocchio at one state (for tests and tools)."""
    model, data = rigid_body.model, rigid_body.data
    tau, dq, dv, M = rnea_derivatives(q, v, a, *chain.arrays())
    ref_dq, ref_dv, ref_M = pin.computeRNEADerivatives(model, data, q, v, a)
    ref_M = np.triu(ref_M) + np.triu(ref_M, 1).T
    pairs = [(tau, pin.rnea(model, data, q, v, a)), (dq, ref_dq), (dv, ref_dv), (M, ref_M),
             (forward_dynamics(q, v, tau, *chain.arrays()), a)]
    return max(float(np.max(np.abs(x - y)) / max(1.0, float(np.max(np.abs(y))))) for x, y in pairs)
