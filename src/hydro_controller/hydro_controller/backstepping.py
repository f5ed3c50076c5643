"""Backstepping controllers of section 4: mRBFNN-RISE (C1), feedback linearization (C2), ablations.

One law, eqs. (29)-(33), with two switches: ``use_nn`` (the network estimates ``hat Delta_t1``,
``hat Delta_t2`` of eqs. 21-24) and ``use_rise`` (the integrals ``alpha2s2`` of eq. 30 and
``u_s2`` of eq. 33). C1 has both; C2 has neither (NOTES.md); the ablations one each.

``y_ddot`` and ``alpha2_dot`` (NOTES.md section 2) are computed from the nominal model:
``y_ddot_hat = M^-1 (S x3 - C y_dot - G + hat Delta_t1)`` (pinocchio ABA, with the previous
update's ``hat Delta_t1``, which breaks the loop through network 1's input), and
``alpha2_dot = alpha2_dot_c`` is the exact time derivative of ``alpha2`` with ``x2_dot`` replaced by
``y_ddot_hat`` and the unknown jerk in ``chi_dot`` set to zero; what that leaves out is the
``alpha2_dot_u`` the robust terms must absorb. Write ``alpha2 = S^-1 a`` with
``a = tau_ref - hat Delta_t1 - (k_r1 + k_s) z2 + alpha2s2`` and
``tau_ref = M a_ref + C y_dot + G`` (RNEA at ``a_ref = x1d_ddot - k1 z1_dot - k2 z2``), so
``a_dot = dtau/dq y_dot + dtau/dv y_ddot + M a_ref_dot - hat Delta_t1_dot - (k_r1 + k_s) z2_dot
+ alpha2s2_dot`` with pinocchio's RNEA derivatives, and ``alpha2_dot = (a_dot - alpha2 S' y_dot)/S``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from hydro_common.errors import ConfigError
from hydro_common.params import check_value
from hydro_common.signals import Measurement
from hydro_controller.params import GAIN_SPECS, NN_SPECS
from hydro_controller.rbfnn import AdaptiveWeights, GaussianLayer, grid_centres
from hydro_plant.hydraulics import HydraulicModel
from hydro_plant.kernels import force_dynamics_terms
from hydro_plant.rigid_body import RigidBodyModel
from hydro_trajectory.trajectories import ReferenceSample

SIGNAL_NAMES = ("z1", "z2", "z3", "alpha2", "alpha2_dot", "delta_t1_hat", "delta_t2_hat", "w1_norm", "w2_norm",
                "alpha2s2", "u_s2", "y_ddot_hat", "u_unsaturated")


class BacksteppingController:
    """Eqs. (29)-(33) on the nominal model; see the module docstring for the options."""

    def __init__(self, name: str, params: dict[str, Any], rigid_body: RigidBodyModel, hydraulics: HydraulicModel,
                 dt: float, use_nn: bool, use_rise: bool) -> None:
        self.name = name
        self.rb = rigid_body
        self.hyd = hydraulics
        self.n = rigid_body.n
        self.dt = float(dt)
        self.use_nn = use_nn
        self.use_rise = use_rise
        self._apply_gains(params)
        n = self.n
        grid = list(params["nn1.grid"])
        if int(np.prod(grid)) != params["nn1.nodes"]:
            raise ConfigError("nn1.grid", f"the grid {grid} has {int(np.prod(grid))} points, nn1.nodes is "
                              f"{params['nn1.nodes']}")
        ranges1 = np.column_stack([np.ones(n), params["nn1.position_range"], params["nn1.velocity_range"],
                                   params["nn1.acceleration_range"]])
        self.net1 = GaussianLayer(grid_centres(grid, dims_offset=1), ranges1, params["nn1.width"])
        self.net2 = GaussianLayer(grid_centres([params["nn2.nodes"]]), params["nn2.position_range"][:, None],
                                  params["nn2.width"])
        self._nn_params = params
        self.reset()

    # -- parameters ------------------------------------------------------------------------
    def _apply_gains(self, p: dict[str, Any]) -> None:
        self.k1, self.k2, self.k3 = p["gains.k1"], p["gains.k2"], p["gains.k3"]
        self.kr1, self.kr2, self.ks = p["gains.kr1"], p["gains.kr2"], p["gains.ks"]
        self.beta1, self.beta2 = p["gains.beta1"], p["gains.beta2"]

    def set_gains(self, values: dict[str, Any]) -> None:
        """Change gains at run time; all are validated before any is applied."""
        specs = {s.name: s for s in GAIN_SPECS}
        checked = {}
        for key, value in values.items():
            if key not in specs:
                raise ConfigError(key, f"not a run-time gain of {self.name}; one of {', '.join(sorted(specs))}")
            checked[key] = check_value(specs[key], value, self.n)
        current = {s.name: getattr(self, s.name.split(".")[1]) for s in GAIN_SPECS}
        current.update(checked)
        self._apply_gains(current)

    def reset(self) -> None:
        """Zero the integrals and the network weights."""
        n, p = self.n, self._nn_params
        self.w1 = AdaptiveWeights(n, self.net1.nodes, p["nn1.gamma"], p["nn1.weight_bound"], p["nn1.rate_bound"])
        self.w2 = AdaptiveWeights(n, self.net2.nodes, p["nn2.gamma"], p["nn2.weight_bound"], p["nn2.rate_bound"])
        self.alpha2s2 = np.zeros(n)  # eq. (30) RISE integral [N, N*m for a motor]
        self.u_s2 = np.zeros(n)  # eq. (33) RISE integral [N/s, N*m/s]
        self.delta_t1_hat = np.zeros(n)
        self.signals: dict[str, np.ndarray] = {k: np.zeros(n) for k in SIGNAL_NAMES}

    # -- the law ---------------------------------------------------------------------------
    def update(self, t: float, state: Measurement, reference: ReferenceSample) -> np.ndarray:
        """Valve command for one control period (eqs. 29-33), then the integrals advance by ``dt``."""
        rb, hyd = self.rb, self.hyd
        q, v = state.position, state.velocity
        x3 = hyd.A1 * state.pressure_1 - hyd.A2 * state.pressure_2
        xs, S, dS = hyd.linkage.kinematics(q)
        k1, k2, k3 = self.k1, self.k2, self.k3
        krs = self.kr1 + self.ks

        # x2_dot estimate from the nominal model, with the previous hat Delta_t1
        y_ddot = pin.aba(rb.model, rb.data, q, v, S * x3 + self.delta_t1_hat).copy()

        # eq. (29)
        z1 = q - reference.position
        z1_dot = v - reference.velocity
        z2 = z1_dot + k1 * z1
        z1_ddot = y_ddot - reference.acceleration
        z2_dot = z1_ddot + k1 * z1_dot

        # networks, eqs. (21)-(22), and their adaptive rates, eqs. (23)-(24) (tau_2 needs z3)
        if self.use_nn:
            chi = np.column_stack([np.ones(self.n), q, v, y_ddot])
            chi_dot = np.column_stack([np.zeros(self.n), v, y_ddot, np.zeros(self.n)])  # jerk unknown
            h1, h1_dot = self.net1.with_rate(chi, chi_dot)
            h2 = self.net2(q[:, None])
            d1_hat = self.w1.estimate(h1)
            w1_dot = self.w1.rate(h1 * z2[:, None])
            d1_hat_dot = self.w1.estimate(h1_dot) + np.einsum("nh,nh->n", w1_dot, h1)
            d2_hat = self.w2.estimate(h2)
        else:
            d1_hat = d1_hat_dot = d2_hat = np.zeros(self.n)

        # eq. (30): alpha2 = S^-1 [alpha2a + alpha2s1 + alpha2s2], with M a_ref + C v + G from RNEA
        a_ref = reference.acceleration - k1 * z1_dot - k2 * z2
        dtau_dq, dtau_dv, M = pin.computeRNEADerivatives(rb.model, rb.data, q, v, a_ref)
        tau_ref = rb.data.tau.copy()
        M = np.triu(M) + np.triu(M, 1).T
        a = tau_ref - d1_hat - krs * z2 + self.alpha2s2
        alpha2 = a / S
        alpha2s2_dot = -(krs * k2 * z2 + self.beta1 * np.sign(z2)) if self.use_rise else np.zeros(self.n)
        a_ref_dot = reference.jerk - k1 * z1_ddot - k2 * z2_dot
        a_dot = dtau_dq @ v + dtau_dv @ y_ddot + M @ a_ref_dot - d1_hat_dot - krs * z2_dot + alpha2s2_dot
        alpha2_dot = (a_dot - alpha2 * dS * v) / S

        # eq. (29): z3; eq. (33): u = f1^-1 (u_a + u_s1 + u_s2)
        z3 = x3 - alpha2
        ones = np.ones(self.n)
        _, f2, f3 = force_dynamics_terms(ones, xs, S, v, state.pressure_1, state.pressure_2, hyd.A1, hyd.A2,
                                         hyd.V01, hyd.V02, hyd.kt, hyd.ps, hyd.pr, hyd.beta, hyd.Ct)
        u_a = f2 + f3 + alpha2_dot - d2_hat
        u_s1 = -(self.kr2 + k3) * z3
        total = u_a + u_s1 + self.u_s2
        f1, _, _ = force_dynamics_terms(total, xs, S, v, state.pressure_1, state.pressure_2, hyd.A1, hyd.A2,
                                        hyd.V01, hyd.V02, hyd.kt, hyd.ps, hyd.pr, hyd.beta, hyd.Ct)
        u = total / np.maximum(f1, 1e-12)

        # integrals advance by one period (explicit Euler)
        dt = self.dt
        if self.use_rise:
            self.alpha2s2 = self.alpha2s2 + dt * alpha2s2_dot
            self.u_s2 = self.u_s2 - dt * (self.kr2 * k3 * z3 + self.beta2 * np.sign(z3))
        if self.use_nn:
            self.w1.integrate(w1_dot, dt)
            self.w2.integrate(self.w2.rate(h2 * z3[:, None]), dt)
        self.delta_t1_hat = d1_hat

        sig = self.signals
        sig["z1"], sig["z2"], sig["z3"] = z1, z2, z3
        sig["alpha2"], sig["alpha2_dot"] = alpha2, alpha2_dot
        sig["delta_t1_hat"], sig["delta_t2_hat"] = d1_hat, d2_hat
        sig["w1_norm"], sig["w2_norm"] = self.w1.norms(), self.w2.norms()
        sig["alpha2s2"], sig["u_s2"] = self.alpha2s2, self.u_s2
        sig["y_ddot_hat"], sig["u_unsaturated"] = y_ddot, u
        return np.clip(u, -1.0, 1.0)
