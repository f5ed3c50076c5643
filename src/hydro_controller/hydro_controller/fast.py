"""The backstepping law's update as one compiled function, for the fast simulation path.

:meth:`BacksteppingController.update <hydro_controller.backstepping.BacksteppingController.update>`
is the reference: it calls pinocchio's RNEA derivatives (and, for ``acceleration.source: model``,
ABA) from Python, then the compiled law. :func:`update` does the same steps with the same kernels
(:func:`~hydro_model.kernels.actuator_kinematics`, :func:`~hydro_controller.law.errors`,
:func:`~hydro_controller.law.control`) and the compiled rigid body of :mod:`hydro_model.chain`,
so a loop can call it without leaving machine code. :class:`CompiledBackstepping` packs one
controller's parameters and shares its state arrays (weights, integrals, signals), so the
controller object sees every update.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_controller.backstepping import BacksteppingController
from hydro_controller.base import Controller
from hydro_controller.law import control, errors
from hydro_model.chain import SerialChain, chain_of, forward_dynamics, rnea_derivatives
from hydro_model.jit import compiled
from hydro_model.kernels import actuator_kinematics


def unsupported(controller: Controller) -> str | None:
    """Why :func:`update` cannot stand in for ``controller.update``, or ``None`` when it can."""
    if type(controller) is not BacksteppingController:
        return f"the {controller.name} controller"
    if chain_of(controller.rb) is None:
        return "the URDF is not a serial chain of revolute joints"
    return None


class CompiledBackstepping:
    """``args``: what :func:`update` takes after the measurement and the reference, for one
    :class:`BacksteppingController`, sharing its weight, integral and signal arrays."""

    def __init__(self, ctrl: BacksteppingController) -> None:
        reason = unsupported(ctrl)
        if reason is not None:
            raise ValueError(f"the compiled law does not support {reason}")
        self.controller = ctrl
        hyd, lk = ctrl.hyd, ctrl.hyd.linkage
        n1, n2, w1, w2 = ctrl.net1, ctrl.net2, ctrl.w1, ctrl.w2
        # memory rows: previous velocity, filtered acceleration, hat Delta_t1; flag: velocity seen
        self.memory = np.zeros((3, ctrl.n))
        self.flag = np.zeros(1)
        self.chain = SerialChain(ctrl.rb)
        self.args: tuple[Any, ...] = (
            lk.is_cylinder, lk.l1, lk.l2, lk.y0, lk.l0, ctrl.gains, hyd.A1, hyd.A2, hyd.V01, hyd.V02, hyd.kt,
            hyd.ps, hyd.pr, hyd.beta, hyd.Ct, ctrl.use_nn, ctrl.use_rise, ctrl.dt,
            n1.centres, n1.ranges, n1.inv_2b2, w1.W, w1.gamma, w1.bound, w1.rate_bound,
            n2.centres, n2.ranges, n2.inv_2b2, w2.W, w2.gamma, w2.bound, w2.rate_bound,
            ctrl.integrals, ctrl.signal_array, ctrl.acceleration_source == "model", ctrl._alpha, self.memory,
            self.flag, *self.chain.arrays())
        self.load()

    def load(self) -> None:
        """Take the controller's acceleration filter and ``hat Delta_t1`` into :attr:`memory`."""
        c = self.controller
        self.flag[0] = 0.0 if c._v_prev is None else 1.0
        if c._v_prev is not None:
            self.memory[0] = c._v_prev
        self.memory[1] = c._a_filtered
        self.memory[2] = c.delta_t1_hat

    def store(self) -> None:
        """Hand :attr:`memory` back to the controller (after a compiled run)."""
        c = self.controller
        c._v_prev = self.memory[0].copy() if self.flag[0] > 0.0 else None
        c._a_filtered = self.memory[1].copy()
        c.delta_t1_hat = self.memory[2].copy()


@compiled
def update(q: np.ndarray, v: np.ndarray, p1: np.ndarray, p2: np.ndarray, x1d: np.ndarray, x1d_dot: np.ndarray,
           x1d_ddot: np.ndarray, x1d_jerk: np.ndarray, is_cylinder: np.ndarray, l1: np.ndarray, l2: np.ndarray,
           y0: np.ndarray, l0: np.ndarray, gains: np.ndarray, A1: np.ndarray, A2: np.ndarray, V01: np.ndarray,
           V02: np.ndarray, kt: np.ndarray, ps: float, pr: float, beta: float, Ct: np.ndarray, use_nn: bool,
           use_rise: bool, dt: float, centres1: np.ndarray, ranges1: np.ndarray, inv_2b2_1: float, W1: np.ndarray,
           gamma1: np.ndarray, bound1: np.ndarray, rate_bound1: np.ndarray, centres2: np.ndarray,
           ranges2: np.ndarray, inv_2b2_2: float, W2: np.ndarray, gamma2: np.ndarray, bound2: np.ndarray,
           rate_bound2: np.ndarray, integrals: np.ndarray, signals: np.ndarray, model_acceleration: bool,
           alpha: float, memory: np.ndarray, flag: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
           axis: np.ndarray, mass: np.ndarray, com: np.ndarray, inertia: np.ndarray, gravity: np.ndarray
           ) -> np.ndarray:  # pragma: no cover - compiled
    """The saturated valve command of one period (eqs. 29-33), as ``BacksteppingController.update``."""
    xs, S, dS = actuator_kinematics(is_cylinder, q, l1, l2, y0, l0)
    if model_acceleration:
        lumped = memory[2] - integrals[0] if use_rise else memory[2].copy()
        y_ddot = forward_dynamics(q, v, S * (A1 * p1 - A2 * p2) + lumped, rotation, translation, axis, mass, com,
                                  inertia, gravity)
    else:
        # backward difference of the measured velocity through a first-order low-pass
        if flag[0] == 0.0:
            memory[0] = v
            flag[0] = 1.0
        raw = (v - memory[0]) / dt
        memory[0] = v
        memory[1] = memory[1] + alpha * (raw - memory[1])
        y_ddot = memory[1].copy()
    z1, z1_dot, z2, a_ref = errors(q, v, x1d, x1d_dot, x1d_ddot, gains[0], gains[1])
    tau, dtau_dq, dtau_dv, M = rnea_derivatives(q, v, a_ref, rotation, translation, axis, mass, com, inertia,
                                                gravity)
    u, d1_hat = control(q, v, p1, p2, xs, S, dS, y_ddot, z1, z1_dot, z2, x1d_ddot, x1d_jerk, tau, dtau_dq, dtau_dv,
                        M, gains, A1, A2, V01, V02, kt, ps, pr, beta, Ct, use_nn, use_rise, dt,
                        centres1, ranges1, inv_2b2_1, W1, gamma1, bound1, rate_bound1,
                        centres2, ranges2, inv_2b2_2, W2, gamma2, bound2, rate_bound2, integrals, signals)
    memory[2] = d1_hat
    out = np.empty(u.size)
    for i in range(u.size):
        out[i] = min(max(u[i], -1.0), 1.0)
    return out
