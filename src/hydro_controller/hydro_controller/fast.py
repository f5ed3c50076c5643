"""The backstepping law's update as one compiled function, for the fast simulation path.

:meth:`BacksteppingController.update <hydro_controller.backstepping.BacksteppingController.update>`
is the reference: it calls pinocchio's RNEA derivatives (and, for ``acceleration.source: model``,
ABA) from Python, then the compiled law. :func:`update_into` does the same steps with the same kernels
(:func:`~hydro_model.kernels.actuator_kinematics`, :func:`~hydro_controller.law.errors`,
:func:`~hydro_controller.law.control`) and the compiled rigid body of :mod:`hydro_model.chain`,
so a loop can call it without leaving machine code. Of the RNEA derivatives ``alpha2_dot`` needs
one combination, ``d tau_ref/dt`` along ``(y_dot, y_ddot, a_ref_dot)``: :func:`update_into` takes it as
one tangent of the RNEA pass, not the nine of the full Jacobians and ``M``.
:class:`CompiledBackstepping` packs one controller's parameters and shares its state arrays
(weights, integrals, signals: :meth:`BacksteppingController.state_arrays
<hydro_controller.backstepping.BacksteppingController.state_arrays>`), so the controller object sees every
update, and takes the rest in and out by the controller's ``pack`` and ``unpack``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_controller.backstepping import BacksteppingArrays
from hydro_controller.base import Controller
from hydro_controller.law import NetworkArrays, control_into, errors_into
from hydro_model.chain import (
    ROW_A,
    ROW_DA,
    ROW_DQ,
    ROW_DTAU,
    ROW_DV,
    ROW_Q,
    ROW_TAU,
    ROW_TORQUE,
    ROW_V,
    ROWS,
    SerialChain,
    chain_of,
    forward_dynamics_into,
    rnea_into,
)
from hydro_model.jit import uncounted
from hydro_model.kernels import joint_kinematics


def unsupported(controller: Controller) -> str | None:
    """Why :func:`update_into` cannot stand in for ``controller.update``, or ``None`` when it can."""
    arrays = controller.state_arrays()
    if arrays is None or arrays.kernel != "backstepping":
        return f"the {controller.name} controller"
    return chain_unsupported(arrays)


def chain_unsupported(arrays: BacksteppingArrays) -> str | None:
    """Why the compiled rigid body cannot stand in for the law's pinocchio model, or ``None``."""
    if chain_of(arrays.rigid_body) is None:
        return "the URDF is not a serial chain of revolute joints"
    return None


class CompiledBackstepping:
    """``args``: what :func:`update_into` takes after the measurement and the reference, for one
    :class:`BacksteppingController`, sharing its weight, integral and signal arrays
    (:meth:`BacksteppingController.state_arrays`); the rest of its state is taken into :attr:`memory`
    and handed back by the law's :meth:`~BacksteppingController.pack` and
    :meth:`~BacksteppingController.unpack`."""

    def __init__(self, arrays: BacksteppingArrays) -> None:
        reason = chain_unsupported(arrays)
        if reason is not None:
            raise ValueError(f"the compiled law does not support {reason}")
        self.arrays = arrays
        self.controller = ctrl = arrays.law
        # memory rows: previous velocity, filtered acceleration, hat Delta_t1, a state filter's model
        # acceleration; flag: velocity seen, that acceleration given for the next update
        self.memory = np.zeros((4, ctrl.n))
        self.flag = np.zeros(2)
        self.chain = SerialChain(arrays.rigid_body)
        a = arrays
        self.args: tuple[Any, ...] = (
            a.linkage, a.gains, a.hydraulics, a.scalars, a.net1, a.net2, a.use_nn, a.use_rise, a.integrals, a.signals,
            a.model_acceleration, a.alpha, self.memory, self.flag, self.chain.body, np.zeros((ROWS, ctrl.n)),
            self.chain.workspace(), np.zeros((9, ctrl.n)), np.zeros(3 * a.net1[0].shape[0] + 2 * a.net2[0].shape[0]),
            np.zeros((2, ctrl.n)))
        self.load()

    @classmethod
    def of(cls, controller: Controller) -> CompiledBackstepping:
        """The compiled law of ``controller``; raises ValueError where :func:`unsupported` says why not."""
        arrays = controller.state_arrays()
        if arrays is None or arrays.kernel != "backstepping":
            raise ValueError(f"the compiled law does not support the {controller.name} controller")
        return cls(arrays)

    def load(self) -> None:
        """Take the controller's acceleration filter and ``hat Delta_t1`` into :attr:`memory`."""
        self.controller.pack(self.memory, self.flag)

    def store(self) -> None:
        """Hand :attr:`memory` back to the controller (after a compiled run)."""
        self.controller.unpack(self.memory, self.flag)


@uncounted
def update_into(q: np.ndarray, v: np.ndarray, p1: np.ndarray, p2: np.ndarray, x1d: np.ndarray, x1d_dot: np.ndarray,
                x1d_ddot: np.ndarray, x1d_jerk: np.ndarray, linkage: tuple[Any, ...], gains: np.ndarray,
                hydraulics: np.ndarray, scalars: np.ndarray, net1: NetworkArrays, net2: NetworkArrays, use_nn: bool,
                use_rise: bool, integrals: np.ndarray, signals: np.ndarray, model_acceleration: bool, alpha: float,
                memory: np.ndarray, flag: np.ndarray, body: np.ndarray, rows: np.ndarray, work: np.ndarray,
                vectors: np.ndarray, scratch: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The saturated valve command of one period (eqs. 29-33), as ``BacksteppingController.update``,
    into ``out[0]`` (allocates nothing and counts no references: the compiled loop's law).
    ``linkage`` is ``(is_cylinder, l1, l2, y0, l0)``, ``body`` :attr:`SerialChain.body`, ``rows`` and
    ``work`` the rigid body's vectors array and workspace, ``vectors`` ``(9, n)``, ``scratch`` and
    ``out`` :func:`~hydro_controller.law.control_into`'s, the rest its tables and the acceleration
    estimate's memory."""
    n = q.size
    # the period's vectors: x_s, S, dS/dy (eqs. 9-13), then law.errors' five rows
    for i in range(n):
        rows[ROW_Q, i] = q[i]
        rows[ROW_V, i] = v[i]
        vectors[0, i], vectors[1, i], vectors[2, i] = joint_kinematics(linkage[0][i], q[i], linkage[1][i],
                                                                       linkage[2][i], linkage[3][i], linkage[4][i])
    xs, S, dS = vectors[0], vectors[1], vectors[2]
    if flag[1] > 0.0:  # a state filter's model acceleration (memory row 3), through the same low-pass
        flag[0] = 0.0
        flag[1] = 0.0
        for i in range(n):
            memory[1, i] = memory[1, i] + alpha * (memory[3, i] - memory[1, i])
        y_ddot = memory[1]
    elif model_acceleration:
        for i in range(n):
            lumped = memory[2, i] - integrals[0, i] if use_rise else memory[2, i]
            rows[ROW_TORQUE, i] = S[i] * (hydraulics[0, i] * p1[i] - hydraulics[1, i] * p2[i]) + lumped
        forward_dynamics_into(rows, body, work)
        for i in range(n):
            vectors[8, i] = rows[ROW_A, i]
        y_ddot = vectors[8]
    else:
        # backward difference of the measured velocity through a first-order low-pass
        dt = scalars[3]
        if flag[0] == 0.0:
            for i in range(n):
                memory[0, i] = v[i]
            flag[0] = 1.0
        for i in range(n):
            raw = (v[i] - memory[0, i]) / dt
            memory[0, i] = v[i]
            memory[1, i] = memory[1, i] + alpha * (raw - memory[1, i])
        y_ddot = memory[1]
    errors_into(q, v, x1d, x1d_dot, x1d_ddot, x1d_jerk, y_ddot, gains[0], gains[1], vectors[3:])
    # tau_ref and its rate along (y_dot, y_ddot, a_ref_dot), one tangent pass
    for i in range(n):
        rows[ROW_A, i] = vectors[5, i]
        rows[ROW_DQ, i] = v[i]
        rows[ROW_DV, i] = y_ddot[i]
        rows[ROW_DA, i] = vectors[7, i]
    rnea_into(rows, body, work, True)
    control_into((q, v, p1, p2, xs, S, dS, y_ddot, vectors[3], vectors[4], vectors[6], rows[ROW_TAU], rows[ROW_DTAU]),
                 gains, hydraulics, scalars, net1, net2, use_nn, use_rise, integrals, signals, scratch, out)
    for i in range(n):
        memory[2, i] = out[1, i]
        out[0, i] = min(max(out[0, i], -1.0), 1.0)
