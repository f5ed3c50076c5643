"""Compiled rigid-body dynamics of a serial chain of revolute joints, for the fast simulation path.

:class:`~hydro_model.rigid_body.RigidBodyModel` (pinocchio, from the URDF) stays the reference:
:class:`SerialChain` takes the joint placements, axes and body inertias (payload included) of the
URDF as :mod:`hydro_model.urdf` reads it (the tests check it against pinocchio's model), and the
kernels below evaluate eq. (1) from them without leaving machine code, so a whole control period
can run compiled. The tests check every kernel against pinocchio to 1e-12.

- :func:`rnea_into` is the recursive Newton-Euler algorithm (``tau = M(q) a + C(q, v) v + G(q)``),
  optionally carried forward together with one tangent direction ``(dq, dv, da)`` (forward-mode
  differentiation, exact up to rounding): the derivative of ``tau`` along it. The controller's
  ``alpha2_dot`` needs exactly one such derivative, ``d tau_ref / dt`` along ``(y_dot, y_ddot,
  a_ref_dot)``, not the full Jacobians.
- :func:`crba_into` is the composite rigid body algorithm: ``M(q)``.
- :func:`forward_dynamics_into` solves ``M a = tau - C v - G`` by Cholesky (one RNEA pass for the
  bias, the CRBA for ``M``): for three joints cheaper than the articulated-body algorithm.
- :func:`rnea_derivatives` (``dtau/dq``, ``dtau/dv`` one tangent per column, and ``M``, for the
  tests against pinocchio's ``computeRNEADerivatives``).

Conventions: motion vectors ``(angular, linear)`` at each body frame's origin, in body
coordinates; body ``i`` hangs from body ``i - 1`` (the base for ``i = 0``) at the fixed placement
``(R_i, p_i)`` followed by a rotation ``q_i`` about the unit axis ``a_i`` of the joint frame.
Inside the kernels 3-vectors are tuples (numba keeps them in registers) and every array a kernel
needs is one of few: every array a compiled call takes or unpacks costs it reference counting,
which had taken a third of a compiled run.
"""

from __future__ import annotations

import math

import numpy as np

from hydro_model.jit import compiled, inlined
from hydro_model.rigid_body import RigidBodyModel, pin
from hydro_model.urdf import GRAVITY

#: Columns of :attr:`SerialChain.body`, one row per body: the joint placement's rotation
#: (row-major) and translation [m] in the parent's frame, the unit joint axis, then the body's
#: spatial inertia at its frame's origin: mass [kg], first moment ``h = m c`` [kg*m] and the
#: rotational inertia about the origin [kg*m^2] as ``xx, yy, zz, xy, xz, yz``.
#: Row 0 also holds gravity [m/s^2] in the base frame (:data:`BODY_GRAVITY`).
BODY_ROTATION, BODY_TRANSLATION, BODY_AXIS, BODY_MASS, BODY_MOMENT, BODY_INERTIA = 0, 9, 12, 15, 16, 19
BODY_GRAVITY = 25
BODY_COLUMNS = 28
#: Rows of the ``(ROWS, n)`` vectors array the kernels read and write (:func:`rnea_into`,
#: :func:`forward_dynamics_into`): joint angles [rad], rates [rad/s], accelerations [rad/s^2], the
#: tangent direction (dq, dv, da), RNEA's torque [N*m] and its derivative along the direction, and
#: the applied torque [N*m] forward dynamics takes.
ROW_Q, ROW_V, ROW_A, ROW_DQ, ROW_DV, ROW_DA, ROW_TAU, ROW_DTAU, ROW_TORQUE = range(9)
ROWS = 9
#: Columns of a kernel workspace (:func:`chain_workspace`), one row per body: the body's rotation
#: to its parent at the current ``q`` (row-major), its force and the force's tangent (angular,
#: linear: 6 each), the composite inertia of the body and its descendants (mass, first moment,
#: rotational inertia as in :data:`BODY_INERTIA`: 10), then the body's row of ``M`` (``n``).
WORK_FRAME, WORK_FORCE, WORK_TANGENT, WORK_COMPOSITE, WORK_MASS_MATRIX = 0, 9, 15, 21, 31


class UnsupportedModelError(ValueError):
    """The model is not a serial chain of revolute joints the compiled kernels handle."""


def body_table(rotation: np.ndarray, translation: np.ndarray, axis: np.ndarray, mass: np.ndarray, com: np.ndarray,
               inertia: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """The kernels' ``(n, BODY_COLUMNS)`` table (:data:`BODY_ROTATION` ...) from the URDF's arrays:
    the inertia about the centre of mass ``c`` moved to the frame's origin (parallel axes)."""
    n = mass.size
    table = np.zeros((n, BODY_COLUMNS))
    for i in range(n):
        c = com[i]
        Io = inertia[i] + mass[i] * (float(c @ c) * np.eye(3) - np.outer(c, c))
        table[i, BODY_ROTATION:BODY_ROTATION + 9] = rotation[i].ravel()
        table[i, BODY_TRANSLATION:BODY_TRANSLATION + 3] = translation[i]
        table[i, BODY_AXIS:BODY_AXIS + 3] = axis[i]
        table[i, BODY_MASS] = mass[i]
        table[i, BODY_MOMENT:BODY_MOMENT + 3] = mass[i] * c
        table[i, BODY_INERTIA:BODY_INERTIA + 6] = [Io[0, 0], Io[1, 1], Io[2, 2], Io[0, 1], Io[0, 2], Io[1, 2]]
    table[0, BODY_GRAVITY:BODY_GRAVITY + 3] = gravity
    return table


class SerialChain:
    """The kinematic and inertial parameters of a :class:`RigidBodyModel`, packed for the kernels
    (from :attr:`RigidBodyModel.chain`, the URDF as :mod:`hydro_model.urdf` reads it: no pinocchio).

    Arrays (``n`` joints): ``rotation`` ``(n, 3, 3)`` and ``translation`` ``(n, 3)`` [m] of each joint
    placement in its parent's frame, ``axis`` ``(n, 3)``, ``mass`` ``(n,)`` [kg], ``com`` ``(n, 3)``
    [m] and ``inertia`` ``(n, 3, 3)`` [kg*m^2] about the centre of mass, ``gravity`` ``(3,)`` [m/s^2]
    in the base frame; ``body`` the kernels' table of them all (:func:`body_table`). Raises
    :class:`UnsupportedModelError` for anything but a serial chain of revolute joints.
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
        self.body = body_table(self.rotation, self.translation, self.axis, self.mass, self.com, self.inertia,
                               self.gravity)

    def arrays(self) -> tuple[np.ndarray]:
        """The arguments every kernel takes after the state: ``(body,)``."""
        return (self.body,)

    def workspace(self) -> np.ndarray:
        """A scratch array for the kernels (:func:`chain_workspace`)."""
        return chain_workspace(self.n)


def chain_of(rigid_body: RigidBodyModel) -> SerialChain | None:
    """The :class:`SerialChain` of a model, or ``None`` when the kernels cannot handle it."""
    try:
        return SerialChain(rigid_body)
    except UnsupportedModelError:
        return None


@compiled
def chain_workspace(n: int) -> np.ndarray:  # pragma: no cover - compiled
    """The scratch array every kernel takes for ``n`` joints (columns :data:`WORK_FRAME` ...; make
    once, reuse)."""
    return np.zeros((n, WORK_MASS_MATRIX + n))


Vec = tuple[float, float, float]
Mat = tuple[float, float, float, float, float, float, float, float, float]
Sym = tuple[float, float, float, float, float, float]


@compiled
def _cross(a: Vec, b: Vec) -> Vec:  # pragma: no cover - compiled
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@compiled
def _add(a: Vec, b: Vec) -> Vec:  # pragma: no cover - compiled
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@compiled
def _scale(s: float, a: Vec) -> Vec:  # pragma: no cover - compiled
    return (s * a[0], s * a[1], s * a[2])


@compiled
def _dot(a: Vec, b: Vec) -> float:  # pragma: no cover - compiled
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@compiled
def _mv(R: Mat, x: Vec) -> Vec:  # pragma: no cover - compiled
    """``R x`` (``R`` row-major)."""
    return (R[0] * x[0] + R[1] * x[1] + R[2] * x[2], R[3] * x[0] + R[4] * x[1] + R[5] * x[2],
            R[6] * x[0] + R[7] * x[1] + R[8] * x[2])


@compiled
def _mtv(R: Mat, x: Vec) -> Vec:  # pragma: no cover - compiled
    """``R^T x``."""
    return (R[0] * x[0] + R[3] * x[1] + R[6] * x[2], R[1] * x[0] + R[4] * x[1] + R[7] * x[2],
            R[2] * x[0] + R[5] * x[1] + R[8] * x[2])


@compiled
def _sv(J: Sym, x: Vec) -> Vec:  # pragma: no cover - compiled
    """The symmetric ``J`` (``xx, yy, zz, xy, xz, yz``) times ``x``."""
    return (J[0] * x[0] + J[3] * x[1] + J[4] * x[2], J[3] * x[0] + J[1] * x[1] + J[5] * x[2],
            J[4] * x[0] + J[5] * x[1] + J[2] * x[2])


@inlined
def _vec(a: np.ndarray, i: int, j: int) -> Vec:  # pragma: no cover - compiled
    return (a[i, j], a[i, j + 1], a[i, j + 2])


@inlined
def _mat(a: np.ndarray, i: int, j: int) -> Mat:  # pragma: no cover - compiled
    return (a[i, j], a[i, j + 1], a[i, j + 2], a[i, j + 3], a[i, j + 4], a[i, j + 5], a[i, j + 6], a[i, j + 7],
            a[i, j + 8])


@inlined
def _sym(a: np.ndarray, i: int, j: int) -> Sym:  # pragma: no cover - compiled
    return (a[i, j], a[i, j + 1], a[i, j + 2], a[i, j + 3], a[i, j + 4], a[i, j + 5])


@inlined
def _accumulate(a: np.ndarray, i: int, j: int, x: Vec) -> None:  # pragma: no cover - compiled
    a[i, j] += x[0]
    a[i, j + 1] += x[1]
    a[i, j + 2] += x[2]


@inlined
def _store(a: np.ndarray, i: int, j: int, x: Vec) -> None:  # pragma: no cover - compiled
    a[i, j] = x[0]
    a[i, j + 1] = x[1]
    a[i, j + 2] = x[2]


@compiled
def _inertia_times(m: float, h: Vec, J: Sym, w: Vec, v: Vec) -> tuple[Vec, Vec]:  # pragma: no cover - compiled
    """A spatial inertia at the frame's origin (mass ``m``, first moment ``h``, rotational inertia
    ``J`` about the origin) times the motion ``(w, v)``: the momentum ``(J w + h x v, m v + w x h)``."""
    return _add(_sv(J, w), _cross(h, v)), _add(_scale(m, v), _cross(w, h))


@inlined
def frames_into(x: np.ndarray, body: np.ndarray, work: np.ndarray) -> None:  # pragma: no cover - compiled
    """Each body's rotation to its parent at ``q = x[ROW_Q]``, ``R_i Rot(a_i, q_i)`` (Rodrigues), into
    the :data:`WORK_FRAME` columns of ``work``."""
    for i in range(x.shape[1]):
        q = x[ROW_Q, i]
        c, s = math.cos(q), math.sin(q)
        ex, ey, ez = body[i, BODY_AXIS], body[i, BODY_AXIS + 1], body[i, BODY_AXIS + 2]
        t = 1.0 - c
        r00, r01, r02 = c + ex * ex * t, ex * ey * t - ez * s, ex * ez * t + ey * s
        r10, r11, r12 = ey * ex * t + ez * s, c + ey * ey * t, ey * ez * t - ex * s
        r20, r21, r22 = ez * ex * t - ey * s, ez * ey * t + ex * s, c + ez * ez * t
        for row in range(3):
            p0 = body[i, BODY_ROTATION + 3 * row]
            p1 = body[i, BODY_ROTATION + 3 * row + 1]
            p2 = body[i, BODY_ROTATION + 3 * row + 2]
            work[i, WORK_FRAME + 3 * row] = p0 * r00 + p1 * r10 + p2 * r20
            work[i, WORK_FRAME + 3 * row + 1] = p0 * r01 + p1 * r11 + p2 * r21
            work[i, WORK_FRAME + 3 * row + 2] = p0 * r02 + p1 * r12 + p2 * r22


@inlined
def rnea_into(x: np.ndarray, body: np.ndarray, work: np.ndarray, tangent: bool) -> None:  # pragma: no cover
    """Eq. (1) by RNEA, ``tau = M(q) a + C(q, v) v + G(q)`` [N*m], into ``x[ROW_TAU]``; with
    ``tangent`` also its derivative along the direction ``(x[ROW_DQ], x[ROW_DV], x[ROW_DA])`` into
    ``x[ROW_DTAU]`` (else those rows are not read). ``x`` is the ``(ROWS, n)`` vectors array
    (:data:`ROW_Q` ...), ``work`` :func:`chain_workspace` (its frames are left at ``q``, for
    :func:`crba_into`)."""
    n = x.shape[1]
    frames_into(x, body, work)
    zero = (0.0, 0.0, 0.0)
    # the base accelerates upwards instead of gravity acting on every body
    pw, pv, paw, pal = zero, zero, zero, (-body[0, BODY_GRAVITY], -body[0, BODY_GRAVITY + 1],
                                          -body[0, BODY_GRAVITY + 2])
    tpw, tpv, tpaw, tpal = zero, zero, zero, zero
    for i in range(n):
        R = _mat(work, i, WORK_FRAME)
        r = _vec(body, i, BODY_TRANSLATION)
        ax = _vec(body, i, BODY_AXIS)
        m = body[i, BODY_MASS]
        h = _vec(body, i, BODY_MOMENT)
        inertia = _sym(body, i, BODY_INERTIA)
        ww = _mtv(R, pw)
        vv = _mtv(R, _add(pv, _cross(pw, r)))
        aa = _mtv(R, paw)
        bb = _mtv(R, _add(pal, _cross(paw, r)))
        s = _scale(x[ROW_V, i], ax)  # joint velocity: motion subspace times q_dot
        wi = _add(ww, s)
        vi = vv
        awi = _add(_add(_scale(x[ROW_A, i], ax), aa), _cross(wi, s))
        ali = _add(bb, _cross(vi, s))
        hw, hl = _inertia_times(m, h, inertia, wi, vi)
        gw, gl = _inertia_times(m, h, inertia, awi, ali)
        _store(work, i, WORK_FORCE, _add(_add(gw, _cross(wi, hw)), _cross(vi, hl)))
        _store(work, i, WORK_FORCE + 3, _add(gl, _cross(wi, hl)))
        if tangent:
            # d(R^T x) = R^T dx - dq (axis x R^T x)
            dqi = -x[ROW_DQ, i]
            ts = _scale(x[ROW_DV, i], ax)
            twi = _add(_add(_scale(dqi, _cross(ax, ww)), _mtv(R, tpw)), ts)
            tvi = _add(_scale(dqi, _cross(ax, vv)), _mtv(R, _add(tpv, _cross(tpw, r))))
            tawi = _add(_add(_add(_scale(dqi, _cross(ax, aa)), _mtv(R, tpaw)), _scale(x[ROW_DA, i], ax)),
                        _add(_cross(twi, s), _cross(wi, ts)))
            tali = _add(_add(_scale(dqi, _cross(ax, bb)), _mtv(R, _add(tpal, _cross(tpaw, r)))),
                        _add(_cross(tvi, s), _cross(vi, ts)))
            thw, thl = _inertia_times(m, h, inertia, twi, tvi)
            tgw, tgl = _inertia_times(m, h, inertia, tawi, tali)
            _store(work, i, WORK_TANGENT, _add(_add(_add(tgw, _cross(twi, hw)), _add(_cross(wi, thw),
                                                                                       _cross(tvi, hl))),
                                               _cross(vi, thl)))
            _store(work, i, WORK_TANGENT + 3, _add(_add(tgl, _cross(twi, hl)), _cross(wi, thl)))
            tpw, tpv, tpaw, tpal = twi, tvi, tawi, tali
        pw, pv, paw, pal = wi, vi, awi, ali
    tfw, tfl = zero, zero
    for i in range(n - 1, -1, -1):
        ax = _vec(body, i, BODY_AXIS)
        fw = _vec(work, i, WORK_FORCE)
        fl = _vec(work, i, WORK_FORCE + 3)
        x[ROW_TAU, i] = _dot(ax, fw)
        if tangent:
            tfw = _vec(work, i, WORK_TANGENT)
            tfl = _vec(work, i, WORK_TANGENT + 3)
            x[ROW_DTAU, i] = _dot(ax, tfw)
        if i == 0:
            break
        R = _mat(work, i, WORK_FRAME)
        r = _vec(body, i, BODY_TRANSLATION)
        Rl = _mv(R, fl)
        _accumulate(work, i - 1, WORK_FORCE + 3, Rl)
        _accumulate(work, i - 1, WORK_FORCE, _add(_mv(R, fw), _cross(r, Rl)))
        if tangent:
            # d(R x) = R dx + dq R (axis x x)
            dqi = x[ROW_DQ, i]
            tRl = _mv(R, _add(_scale(dqi, _cross(ax, fl)), tfl))
            _accumulate(work, i - 1, WORK_TANGENT + 3, tRl)
            _accumulate(work, i - 1, WORK_TANGENT, _add(_mv(R, _add(_scale(dqi, _cross(ax, fw)), tfw)),
                                                        _cross(r, tRl)))


@inlined
def crba_into(body: np.ndarray, work: np.ndarray) -> None:  # pragma: no cover - compiled
    """``M(q)`` [kg*m^2], full, by the composite rigid body algorithm, into the
    :data:`WORK_MASS_MATRIX` columns of ``work``, whose frames must be at ``q`` (:func:`frames_into`
    or :func:`rnea_into` at the same ``q``)."""
    n = body.shape[0]
    # composite inertias, tip to base: I_c,i = I_i + (I_c,i+1 seen from frame i)
    m, h, J = 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for i in range(n - 1, -1, -1):
        own_m = body[i, BODY_MASS]
        own_h = _vec(body, i, BODY_MOMENT)
        own = _sym(body, i, BODY_INERTIA)
        if i == n - 1:
            m, h, J = own_m, own_h, own
        else:
            # the child's composite (m, h, J), in frame i + 1, moved into frame i through (R, p):
            # h' = R h + m p; J' = R J R^T + m (|p|^2 E - p p^T) - (g p^T + p g^T) + 2 (p . g) E, g = R h
            R = _mat(work, i + 1, WORK_FRAME)
            p = _vec(body, i + 1, BODY_TRANSLATION)
            g = _mv(R, h)
            # T = R J (J symmetric), then R J R^T's upper triangle
            c0 = (J[0], J[3], J[4])
            c1 = (J[3], J[1], J[5])
            c2 = (J[4], J[5], J[2])
            T0 = (_dot((R[0], R[1], R[2]), c0), _dot((R[0], R[1], R[2]), c1), _dot((R[0], R[1], R[2]), c2))
            T1 = (_dot((R[3], R[4], R[5]), c0), _dot((R[3], R[4], R[5]), c1), _dot((R[3], R[4], R[5]), c2))
            T2 = (_dot((R[6], R[7], R[8]), c0), _dot((R[6], R[7], R[8]), c1), _dot((R[6], R[7], R[8]), c2))
            diag = m * _dot(p, p) + 2.0 * _dot(p, g)
            xx = _dot(T0, (R[0], R[1], R[2])) + diag - m * p[0] * p[0] - 2.0 * g[0] * p[0]
            yy = _dot(T1, (R[3], R[4], R[5])) + diag - m * p[1] * p[1] - 2.0 * g[1] * p[1]
            zz = _dot(T2, (R[6], R[7], R[8])) + diag - m * p[2] * p[2] - 2.0 * g[2] * p[2]
            xy = _dot(T0, (R[3], R[4], R[5])) - m * p[0] * p[1] - g[0] * p[1] - p[0] * g[1]
            xz = _dot(T0, (R[6], R[7], R[8])) - m * p[0] * p[2] - g[0] * p[2] - p[0] * g[2]
            yz = _dot(T1, (R[6], R[7], R[8])) - m * p[1] * p[2] - g[1] * p[2] - p[1] * g[2]
            h = _add(own_h, _add(g, _scale(m, p)))
            m = own_m + m
            J = (own[0] + xx, own[1] + yy, own[2] + zz, own[3] + xy, own[4] + xz, own[5] + yz)
        work[i, WORK_COMPOSITE] = m
        _store(work, i, WORK_COMPOSITE + 1, h)
        for k in range(6):
            work[i, WORK_COMPOSITE + 4 + k] = J[k]
    # column i: the force I_c,i S_i, carried to each ancestor j and projected on its axis
    for i in range(n):
        ax = _vec(body, i, BODY_AXIS)
        fw = _sv(_sym(work, i, WORK_COMPOSITE + 4), ax)
        fl = _cross(ax, _vec(work, i, WORK_COMPOSITE + 1))
        work[i, WORK_MASS_MATRIX + i] = _dot(ax, fw)
        for j in range(i, 0, -1):
            R = _mat(work, j, WORK_FRAME)
            fl = _mv(R, fl)
            fw = _add(_mv(R, fw), _cross(_vec(body, j, BODY_TRANSLATION), fl))
            mji = _dot(_vec(body, j - 1, BODY_AXIS), fw)
            work[j - 1, WORK_MASS_MATRIX + i] = mji
            work[i, WORK_MASS_MATRIX + j - 1] = mji


@inlined
def forward_dynamics_into(x: np.ndarray, body: np.ndarray, work: np.ndarray) -> None:  # pragma: no cover - compiled
    """``a = M^-1 (torque - C v - G)`` [rad/s^2] (what pinocchio's ABA gives) into ``x[ROW_A]``, from
    ``x[ROW_Q]``, ``x[ROW_V]`` and ``x[ROW_TORQUE]``, by Cholesky of ``M``; ``work`` is
    :func:`chain_workspace` (``x[ROW_TAU]`` is left at ``C v + G``)."""
    n = x.shape[1]
    for i in range(n):
        x[ROW_A, i] = 0.0
    rnea_into(x, body, work, False)  # C v + G: RNEA at zero acceleration
    crba_into(body, work)
    # Cholesky M = L L^T in place (lower triangle), then the two triangular solves
    c = WORK_MASS_MATRIX
    for j in range(n):
        s = work[j, c + j]
        for k in range(j):
            s -= work[j, c + k] * work[j, c + k]
        work[j, c + j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = work[i, c + j]
            for k in range(j):
                s -= work[i, c + k] * work[j, c + k]
            work[i, c + j] = s / work[j, c + j]
    for i in range(n):
        s = x[ROW_TORQUE, i] - x[ROW_TAU, i]
        for k in range(i):
            s -= work[i, c + k] * x[ROW_A, k]
        x[ROW_A, i] = s / work[i, c + i]
    for i in range(n - 1, -1, -1):
        s = x[ROW_A, i]
        for k in range(i + 1, n):
            s -= work[k, c + i] * x[ROW_A, k]
        x[ROW_A, i] = s / work[i, c + i]


@compiled
def forward_dynamics(q: np.ndarray, v: np.ndarray, tau: np.ndarray, body: np.ndarray
                     ) -> np.ndarray:  # pragma: no cover - compiled
    """:func:`forward_dynamics_into` at ``(q, v)`` under the torque ``tau`` [N*m], into a new array."""
    n = q.size
    x = np.zeros((ROWS, n))
    x[ROW_Q] = q
    x[ROW_V] = v
    x[ROW_TORQUE] = tau
    forward_dynamics_into(x, body, chain_workspace(n))
    a: np.ndarray = x[ROW_A].copy()
    return a


@compiled
def rnea_derivatives(q: np.ndarray, v: np.ndarray, a: np.ndarray, body: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """``tau``, ``dtau/dq``, ``dtau/dv`` and ``M`` (full, symmetric) at ``(q, v, a)``: what
    pinocchio's ``computeRNEADerivatives`` gives; one tangent of :func:`rnea_into` per column of
    the derivatives, ``M`` by :func:`crba_into`."""
    n = q.size
    work = chain_workspace(n)
    x = np.zeros((ROWS, n))
    x[ROW_Q] = q
    x[ROW_V] = v
    x[ROW_A] = a
    out = np.empty((2, n, n))
    for kind in range(2):
        for j in range(n):
            x[ROW_DQ:ROW_DA + 1] = 0.0
            x[ROW_DQ + kind, j] = 1.0
            rnea_into(x, body, work, True)
            out[kind, :, j] = x[ROW_DTAU]
    crba_into(body, work)
    return x[ROW_TAU].copy(), out[0].copy(), out[1].copy(), work[:, WORK_MASS_MATRIX:].copy()


def vectors(n: int, **rows: np.ndarray) -> np.ndarray:
    """A ``(ROWS, n)`` vectors array with the named rows set (``q``, ``v``, ``a``, ``dq``, ``dv``,
    ``da``, ``torque``) and the rest zero."""
    x = np.zeros((ROWS, n))
    index = {"q": ROW_Q, "v": ROW_V, "a": ROW_A, "dq": ROW_DQ, "dv": ROW_DV, "da": ROW_DA, "torque": ROW_TORQUE}
    for name, value in rows.items():
        x[index[name]] = value
    return x


def gravity_torque(chain: SerialChain, q: np.ndarray) -> np.ndarray:
    """``G(q)`` [N*m] by the kernels (what pinocchio's ``computeGeneralizedGravity`` gives)."""
    x = vectors(chain.n, q=q)
    rnea_into(x, chain.body, chain.workspace(), False)
    tau: np.ndarray = x[ROW_TAU].copy()
    return tau


def mass_matrix(chain: SerialChain, q: np.ndarray) -> np.ndarray:
    """``M(q)`` [kg*m^2], full, by the kernels' CRBA (what pinocchio's CRBA gives)."""
    work = chain.workspace()
    frames_into(vectors(chain.n, q=q), chain.body, work)
    crba_into(chain.body, work)
    M: np.ndarray = work[:, WORK_MASS_MATRIX:].copy()
    return M


def check_against_pinocchio(rigid_body: RigidBodyModel, chain: SerialChain, q: np.ndarray, v: np.ndarray,
                            a: np.ndarray) -> float:
    """Largest relative difference of the kernels to pinocchio at one state (for tests and tools):
    RNEA, its derivatives, ``M`` (CRBA), forward dynamics, and a directional derivative along
    ``(dq, dv, da)`` as the controller takes one."""
    model, data = rigid_body.model, rigid_body.data
    tau, dq, dv, M = rnea_derivatives(q, v, a, *chain.arrays())
    ref_dq, ref_dv, ref_M = pin.computeRNEADerivatives(model, data, q, v, a)
    ref_M = np.triu(ref_M) + np.triu(ref_M, 1).T
    direction = np.random.default_rng(0).uniform(-1.0, 1.0, size=(3, q.size))
    x = vectors(q.size, q=q, v=v, a=a, dq=direction[0], dv=direction[1], da=direction[2])
    rnea_into(x, chain.body, chain.workspace(), True)
    along = x[ROW_DTAU]
    ref_along = ref_dq @ direction[0] + ref_dv @ direction[1] + ref_M @ direction[2]
    pairs = [(tau, pin.rnea(model, data, q, v, a)), (dq, ref_dq), (dv, ref_dv), (M, ref_M),
             (mass_matrix(chain, q), ref_M), (along, ref_along),
             (forward_dynamics(q, v, tau, *chain.arrays()), a)]
    return max(float(np.max(np.abs(x - y)) / max(1.0, float(np.max(np.abs(y))))) for x, y in pairs)
