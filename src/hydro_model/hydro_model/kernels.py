"""Compiled per-joint kernels of the actuator equations (numba), one function per equation.

The plant integrates these at every RK4 stage and the controllers evaluate ``f1``, ``f2``, ``f3``
with them, so the hot paths make one compiled call instead of dozens of small numpy operations.
The classes in :mod:`hydro_model.actuators` and :mod:`hydro_model.hydraulics` are the documented,
unit-bearing entry points; these kernels take plain float arrays in SI units.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

from hydro_model.jit import compiled, inlined

#: A scalar or a per-joint array (the kernels that serve both).
Num = TypeVar("Num", float, np.ndarray)


@compiled
def joint_kinematics(is_cylinder: bool, y: float, l1: float, l2: float, y0: float, l0: float
                     ) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Eqs. (9)-(13) for one joint: ``x_s``, ``S(y)``, ``dS/dy`` (motor: ``x_s = y``, ``S = 1``)."""
    if is_cylinder:
        ang = y0 + y
        k = l1 * l2
        length = math.sqrt(l1 * l1 + l2 * l2 - 2.0 * k * math.cos(ang))  # eq. (9)
        s = k * math.sin(ang) / length  # eq. (13)
        return length - l0, s, k * math.cos(ang) / length - s * s / length  # eq. (11)
    return y, 1.0, 0.0


@compiled
def actuator_kinematics(is_cylinder: np.ndarray, y: np.ndarray, l1: np.ndarray, l2: np.ndarray, y0: np.ndarray,
                        l0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Eqs. (9)-(13): ``x_s``, ``S(y)`` and ``dS/dy`` per joint (:func:`joint_kinematics`)."""
    n = y.size
    xs = np.empty(n)
    S = np.empty(n)
    dS = np.empty(n)
    for i in range(n):
        xs[i], S[i], dS[i] = joint_kinematics(is_cylinder[i], y[i], l1[i], l2[i], y0[i], l0[i])
    return xs, S, dS


@compiled
def chamber_volumes(xs: Num, A1: Num, A2: Num, V01: Num, V02: Num) -> tuple[Num, Num]:  # pragma: no cover - compiled
    """Eq. (3): ``V1 = V01 + A1 x_s``, ``V2 = V02 - A2 x_s`` [m^3], for scalars or arrays."""
    return V01 + A1 * xs, V02 - A2 * xs


@compiled
def flow_factor_pair(u: float, p1: float, p2: float, ps: float, pr: float
                     ) -> tuple[float, float]:  # pragma: no cover - compiled
    """Eq. (8) as corrected, for one joint: ``R1``, ``R2`` [sqrt(Pa)] chosen by the sign of ``u``."""
    if u >= 0.0:
        return math.sqrt(max(ps - p1, 0.0)), math.sqrt(max(p2 - pr, 0.0))
    return math.sqrt(max(p1 - pr, 0.0)), math.sqrt(max(ps - p2, 0.0))


@compiled
def pressure_rates(spool: np.ndarray, p1: np.ndarray, p2: np.ndarray, xs: np.ndarray, xs_dot: np.ndarray,
                   A1: np.ndarray, A2: np.ndarray, V01: np.ndarray, V02: np.ndarray, kt: np.ndarray, ps: float,
                   pr: float, beta: float, Ct: np.ndarray, d1: np.ndarray, d2: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Eqs. (2)-(4), (7) as corrected in docs/model.md: ``p1_dot``, ``p2_dot`` [Pa/s] per joint."""
    n = p1.size
    p1_dot = np.empty(n)
    p2_dot = np.empty(n)
    for i in range(n):
        p1_dot[i], p2_dot[i] = joint_pressure_rates(spool[i], p1[i], p2[i], xs[i], xs_dot[i], A1[i], A2[i], V01[i],
                                                    V02[i], kt[i], ps, pr, beta, Ct[i], d1[i], d2[i])
    return p1_dot, p2_dot


@compiled
def joint_pressure_rates(spool: float, p1: float, p2: float, xs: float, xs_dot: float, A1: float, A2: float,
                         V01: float, V02: float, kt: float, ps: float, pr: float, beta: float, Ct: float, d1: float,
                         d2: float) -> tuple[float, float]:  # pragma: no cover - compiled
    """:func:`pressure_rates` for one joint."""
    r1, r2 = flow_factor_pair(spool, p1, p2, ps, pr)
    q1 = kt * spool * r1  # eq. (7)
    q2 = kt * spool * r2
    V1, V2 = chamber_volumes(xs, A1, A2, V01, V02)
    leak = Ct * (p1 - p2)
    # eq. (2), chamber 2: +A2*xs_dot (V2 shrinks as xs grows) and +C_t (p1 - p2)
    return beta / V1 * (q1 - A1 * xs_dot - leak) + d1, beta / V2 * (-q2 + A2 * xs_dot + leak) - d2


@compiled
def force_dynamics_terms(u_sign: np.ndarray, xs: np.ndarray, S: np.ndarray, y_dot: np.ndarray, p1: np.ndarray,
                         p2: np.ndarray, A1: np.ndarray, A2: np.ndarray, V01: np.ndarray, V02: np.ndarray,
                         kt: np.ndarray, ps: float, pr: float, beta: float, Ct: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """``f1``, ``f2``, ``f3`` of eq. (15) (docs/model.md §4) per joint (:func:`joint_force_terms`)."""
    n = p1.size
    f1 = np.empty(n)
    f2 = np.empty(n)
    f3 = np.empty(n)
    for i in range(n):
        f1[i], f2[i], f3[i] = joint_force_terms(u_sign[i], xs[i], S[i], y_dot[i], p1[i], p2[i], A1[i], A2[i], V01[i],
                                                V02[i], kt[i], ps, pr, beta, Ct[i])
    return f1, f2, f3


@compiled
def joint_force_terms(u_sign: float, xs: float, S: float, y_dot: float, p1: float, p2: float, A1: float, A2: float,
                      V01: float, V02: float, kt: float, ps: float, pr: float, beta: float, Ct: float
                      ) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """:func:`force_dynamics_terms` for one joint."""
    r1, r2 = flow_factor_pair(u_sign, p1, p2, ps, pr)
    V1, V2 = chamber_volumes(xs, A1, A2, V01, V02)
    a1v1 = A1 / V1
    a2v2 = A2 / V2
    return (beta * kt * (a1v1 * r1 + a2v2 * r2), beta * (A1 * a1v1 + A2 * a2v2) * S * y_dot,
            beta * Ct * (a1v1 + a2v2) * (p1 - p2))


#: Rows of the plant's packed per-joint parameter table (see :func:`stage_rates`).
TABLE_ROWS = ("l1", "l2", "y0", "l0", "A1", "A2", "V01", "V02", "kt", "Ct", "viscous", "coulomb", "inv_tau", "lag",
              "omega", "zeta", "ports_open", "brake_k", "brake_b", "brake_cap", "brake_anchor", "stop_lower",
              "stop_upper")
_STOP_LOWER = TABLE_ROWS.index("stop_lower")
_STOP_UPPER = TABLE_ROWS.index("stop_upper")
#: The end-stop rows of a joint without stops.
NO_STOPS = {"stop_lower": -np.inf, "stop_upper": np.inf}
#: The safety layer's rows with the load-holding valves open and the holding brakes released (the
#: plant's :meth:`lock` changes them; docs/safety.md).
SAFETY_RELEASED = {"ports_open": 1.0, "brake_k": 0.0, "brake_b": 0.0, "brake_cap": 0.0, "brake_anchor": 0.0}

#: Per-joint valve models (the ``lag`` row of the table): the spool follows the command at once,
#: with a first-order lag, or as a second-order servo valve.
VALVE_PROPORTIONAL = 0.0
VALVE_FIRST_ORDER = 1.0
VALVE_SECOND_ORDER = 2.0


@compiled
def spool_rates(model: float, u: float, xv: float, xw: float, inv_tau: float, omega: float, zeta: float
                ) -> tuple[float, float]:  # pragma: no cover - compiled
    """Spool dynamics of one valve: ``xv_dot``, ``xw_dot`` for the spool position ``xv`` [-1, 1] and
    velocity ``xw`` [1/s] under the command ``u``.

    First order: ``xv_dot = (u - xv) / tau``. Second order (servo valve of natural frequency
    ``omega`` [rad/s] and damping ``zeta``): ``xv_ddot = omega^2 (u - xv) - 2 zeta omega xv_dot``.
    The spool travel ends at +-1: held against a stop by a command that pushes it further, the
    spool stays there (the stop takes the force); it leaves as soon as the force reverses.
    """
    if model == VALVE_SECOND_ORDER:
        acc = omega * omega * (u - xv) - 2.0 * zeta * omega * xw
        if (xv >= 1.0 and xw >= 0.0 and acc > 0.0) or (xv <= -1.0 and xw <= 0.0 and acc < 0.0):
            return 0.0, 0.0
        return xw, acc
    if model == VALVE_FIRST_ORDER:
        return (u - xv) * inv_tau, 0.0
    return 0.0, 0.0


@compiled
def stage_rates(x0: np.ndarray, k: np.ndarray, c: float, u: np.ndarray, table: np.ndarray, is_cylinder: np.ndarray,
                ps: float, pr: float, beta: float, v_smooth: float, dt1: np.ndarray, dt2: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """One RK4 stage of the plant, all but the rigid-body solve.

    Evaluates at the stage state ``x = x0 + c k`` (``x = [y, y_dot, p1, p2, xv, xv_dot]``) and
    returns ``x`` and ``dx/dt`` whose acceleration slot holds the net joint torque [N*m]: eq. (14)
    plus ``Delta_t1`` minus friction, which the caller turns into accelerations with pinocchio's ABA.
    ``Delta_t2`` enters eq. (2) as ``d1 = Delta_t2 / (2 A1)``, ``d2 = Delta_t2 / (2 A2)``, so that
    ``A1 d1 + A2 d2 = Delta_t2``. ``table`` rows are :data:`TABLE_ROWS`. The flow sees the spool
    position within its travel, ``clip(xv, -1, 1)``, or ``u`` itself for a proportional valve.
    """
    x = np.empty(x0.size)
    dx = np.empty(x0.size)
    stage_rates_into(x0, k, c, u, table, is_cylinder, ps, pr, beta, v_smooth, dt1, dt2, x, dx)
    return x, dx


@inlined
def stage_rates_into(x0: np.ndarray, k: np.ndarray, c: float, u: np.ndarray, table: np.ndarray,
                     is_cylinder: np.ndarray, ps: float, pr: float, beta: float, v_smooth: float, dt1: np.ndarray,
                     dt2: np.ndarray, x: np.ndarray, dx: np.ndarray) -> None:  # pragma: no cover - compiled
    """:func:`stage_rates` writing into ``x`` and ``dx`` (allocates nothing: the compiled engine's
    inner loop)."""
    n = u.size
    for i in range(x0.size):
        x[i] = x0[i] + c * k[i]
    for i in range(n):
        y, v, p1, p2, xv, xw = x[i], x[n + i], x[2 * n + i], x[3 * n + i], x[4 * n + i], x[5 * n + i]
        lag = table[13, i]
        # a closed load-holding valve (ports_open = 0) closes both actuator ports: no valve flow and no
        # flow disturbance reach the chambers; the actuator's internal leakage (the Ct row) remains
        ports_open = table[16, i]
        spool = (min(max(xv, -1.0), 1.0) if lag > 0.0 else u[i]) * ports_open
        xs, S, _ = joint_kinematics(is_cylinder[i], y, table[0, i], table[1, i], table[2, i], table[3, i])
        A1, A2 = table[4, i], table[5, i]
        p1_dot, p2_dot = joint_pressure_rates(spool, p1, p2, xs, S * v, A1, A2, table[6, i], table[7, i],
                                              table[8, i], ps, pr, beta, table[9, i], 0.5 * dt2[i] / A1 * ports_open,
                                              0.5 * dt2[i] / A2 * ports_open)
        # an engaged holding brake: a stiff spring-damper to where it engaged, at most its capacity
        # (its rows are zero when released; the anchor slides when it slips; docs/safety.md)
        brake = table[17, i] * (y - table[20, i]) + table[18, i] * v
        brake = min(max(brake, -table[19, i]), table[19, i])
        dx[i] = v
        dx[n + i] = (S * (A1 * p1 - A2 * p2) + dt1[i]
                     - table[10, i] * v - table[11, i] * math.tanh(v / v_smooth) - brake)
        dx[2 * n + i] = p1_dot
        dx[3 * n + i] = p2_dot
        dx[4 * n + i], dx[5 * n + i] = spool_rates(lag, u[i], xv, xw, table[12, i], table[14, i], table[15, i])


@inlined
def spool_stop(x: np.ndarray, n: int) -> None:  # pragma: no cover - compiled
    """The spool's end stops, in place on the state ``x``: ``xv`` kept within [-1, 1], and the
    spool velocity that would carry it further lost at the stop (an inelastic impact)."""
    for i in range(n):
        xv = x[4 * n + i]
        if xv > 1.0:
            x[4 * n + i] = 1.0
            x[5 * n + i] = min(x[5 * n + i], 0.0)
        elif xv < -1.0:
            x[4 * n + i] = -1.0
            x[5 * n + i] = max(x[5 * n + i], 0.0)


@inlined
def joint_stops(x: np.ndarray, table: np.ndarray) -> None:  # pragma: no cover - compiled
    """The joints' mechanical end stops (a cylinder's stroke ends, a slewing motor's stops), in place
    on the state ``x``: a joint past its stop (``table`` rows ``stop_lower``, ``stop_upper`` [rad]) is
    put on it and loses the velocity into it (an inelastic impact, as :func:`spool_stop`); the locked
    oil column then takes the load, its pressures rising toward the relief valve's."""
    n = x.size // 6
    for i in range(n):
        if x[i] < table[_STOP_LOWER, i]:
            x[i] = table[_STOP_LOWER, i]
            x[n + i] = max(x[n + i], 0.0)
        elif x[i] > table[_STOP_UPPER, i]:
            x[i] = table[_STOP_UPPER, i]
            x[n + i] = min(x[n + i], 0.0)


@compiled
def rk4_combine(x0: np.ndarray, k1: np.ndarray, k2: np.ndarray, k3: np.ndarray, k4: np.ndarray, h: float, pr: float,
                ps: float) -> np.ndarray:  # pragma: no cover - compiled
    """Classical RK4 update, then chamber pressures clipped to ``[pr, ps]`` (relief, cavitation)
    and the spool to its travel (:func:`spool_stop`)."""
    x = np.empty(x0.size)
    rk4_combine_into(x0, k1, k2, k3, k4, h, pr, ps, x)
    return x


@inlined
def rk4_combine_into(x0: np.ndarray, k1: np.ndarray, k2: np.ndarray, k3: np.ndarray, k4: np.ndarray, h: float,
                     pr: float, ps: float, x: np.ndarray) -> None:  # pragma: no cover - compiled
    """:func:`rk4_combine` into ``x``, which may be ``x0`` itself."""
    w = h / 6.0
    for i in range(x0.size):
        x[i] = x0[i] + w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    n = x.size // 6
    for i in range(2 * n, 4 * n):
        x[i] = min(max(x[i], pr), ps)
    spool_stop(x, n)
