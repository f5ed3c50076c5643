"""Backstepping controllers of section 4: mRBFNN-RISE (C1), feedback linearization (C2), ablations.

One law, eqs. (29)-(33), with two switches: ``use_nn`` (the network estimates ``hat Delta_t1``,
``hat Delta_t2`` of eqs. 21-24) and ``use_rise`` (the integrals ``alpha2s2`` of eq. 30 and
``u_s2`` of eq. 33). C1 has both; C2 has neither (docs/model.md §6); the ablations one each.

``y_ddot`` (the input of network 1 and part of ``alpha2_dot``, docs/model.md §7-8) is not
measured. When the state comes from a filter that supplies its model's acceleration
(``Measurement.acceleration``, ``hydro_controller.compensation``'s state filter) that is used,
through the same low-pass; otherwise one of two estimates, chosen by ``acceleration.source``:

- ``differentiated`` (default): the backward difference of the measured velocity through a
  first-order low-pass (``acceleration.filter_time_constant``). In simulation it is within 1 % of
  the true acceleration (test_controllers.py measures it).
- ``model``: ``M^-1 (S x3 - C y_dot - G + hat Delta_t1)`` on the nominal model (docs/model.md §8),
  with the previous update's ``hat Delta_t1`` (which breaks the loop through network 1's
  input) and, when the RISE integral is on, ``-alpha2s2`` added to it: that integral converges to
  the lumped torque uncertainty. Without it the estimate is off by the whole model error (payload,
  friction, disturbance: several rad/s^2 on the paper scenario), which ``k1 k2 M`` then magnifies in
  ``alpha2_dot``.

``alpha2_dot`` is the exact time derivative of ``alpha2`` with ``x2_dot`` replaced by that
estimate and the unknown jerk in ``chi_dot`` set to zero (what is left out is the
``alpha2_dot_u`` the robust terms absorb). Write ``alpha2 = S^-1 a`` with
``a = tau_ref - hat Delta_t1 - (k_r1 + k_s) z2 + alpha2s2`` and
``tau_ref = M a_ref + C y_dot + G`` (RNEA at ``a_ref = x1d_ddot - k1 z1_dot - k2 z2``); then
``a_dot = dtau/dq y_dot + dtau/dv y_ddot + M a_ref_dot - hat Delta_t1_dot - (k_r1 + k_s) z2_dot
+ alpha2s2_dot`` with pinocchio's RNEA derivatives, and ``alpha2_dot = (a_dot - alpha2 S' y_dot) / S``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from hydro_common.errors import ConfigError
from hydro_common.params import check_value
from hydro_common.signals import Measurement, ValveState
from hydro_controller.backstepping_parts import AccelerationLowPass, K2Pacing, LawTables
from hydro_controller.base import Controller, RejectedUpdateError, SampleClock, finite, held_joints, sane
from hydro_controller.law import (
    GAIN_ROWS,
    SIGNAL_NAMES,
    NetworkArrays,
    control,
    errors,
    hydraulic_table,
    network_arrays,
    tau_ref_rate,
)
from hydro_controller.params import GAIN_SPECS
from hydro_controller.rbfnn import AdaptiveWeights, GaussianLayer, grid_centres
from hydro_model.hydraulics import HydraulicModel
from hydro_model.rigid_body import RigidBodyModel, pin
from hydro_model.trajectories import ReferenceSample

GAIN_NAMES = GAIN_ROWS
_K2 = GAIN_ROWS.index("k2")
#: Rows of the signals that carry the law's state after an update: the estimates hat Delta_t1,
#: hat Delta_t2, the weights' norms, the integrals alpha2s2 and u_s2, the filtered y_ddot.
_STATE_NAMES = ("delta_t1_hat", "delta_t2_hat", "w1_norm", "w2_norm", "alpha2s2", "u_s2", "y_ddot_hat")
_FIRST = SIGNAL_NAMES.index(_STATE_NAMES[0])
STATE_ROWS = slice(_FIRST, _FIRST + len(_STATE_NAMES))
assert SIGNAL_NAMES[_FIRST:_FIRST + len(_STATE_NAMES)] == _STATE_NAMES, "the state rows must be contiguous"


@dataclass(frozen=True)
class BacksteppingArrays:
    """The backstepping law's tables and state as the compiled law (:func:`hydro_controller.fast.update_into`)
    takes them, shared by reference with ``law``: a compiled update advances ``integrals``, the
    networks' weights (``net1[2]``, ``net2[2]``) and ``signals`` in place and the law sees them; a gain
    change and the step set in ``scalars`` act on the compiled update. The rest of the law's state is
    copied in and out by :meth:`BacksteppingController.pack` and :meth:`~BacksteppingController.unpack`.
    Valid until the law's :meth:`~BacksteppingController.reset` (which makes new arrays)."""

    law: BacksteppingController
    #: the nominal rigid body (the compiled law's serial chain is made from it)
    rigid_body: RigidBodyModel
    #: the nominal linkage's ``(is_cylinder, l1, l2, y0, l0)`` (eqs. 9-13) [-, m, m, m, m]
    linkage: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    #: ``(8, n)``, rows :data:`~hydro_controller.law.GAIN_ROWS`
    gains: np.ndarray
    #: ``(6, n)``, rows :data:`~hydro_controller.law.HYDRAULIC_ROWS`
    hydraulics: np.ndarray
    #: entries :data:`~hydro_controller.law.SCALAR_NAMES`; entry 3 is the step of the next update [s]
    scalars: np.ndarray
    net1: NetworkArrays
    net2: NetworkArrays
    use_nn: bool
    use_rise: bool
    #: ``(2, n)``: ``alpha2s2`` of eq. (30) [N, N*m] and ``u_s2`` of eq. (33) [N/s, N*m/s]
    integrals: np.ndarray
    #: ``(len(SIGNAL_NAMES), n)``: the law's :attr:`~BacksteppingController.signal_array`
    signals: np.ndarray
    #: ``y_ddot`` from the nominal model (``acceleration.source`` model), else differentiated
    model_acceleration: bool
    #: the acceleration low-pass's gain over one period
    alpha: float
    kernel: Literal["backstepping"] = "backstepping"


class BacksteppingController(Controller):
    """Eqs. (29)-(33) on the nominal model; see the module docstring for the options."""

    uses_valve_states = False
    takes_sample_age = False  # the compensation wrapper takes the delay; the law answers for the instant given
    has_lumped_estimates = True
    compiled_updates = False  # no compiled update of its own: the wrapper's or hydro-sim's compiled engine runs it
    paced_by_host = False  # the compensation wrapper sets it: it paces by the samples' times, not the law's
    #: The gains before a run-time change, until the next update hands over from them (:meth:`_hand_over`).
    _retuned_from: np.ndarray | None = None

    def __init__(self, name: str, params: dict[str, Any], rigid_body: RigidBodyModel, hydraulics: HydraulicModel,
                 dt: float, use_nn: bool, use_rise: bool) -> None:
        self.name = name
        self.rb = rigid_body
        self.hyd = hydraulics
        self.n = n = rigid_body.n
        self.dt = float(dt)
        self.use_nn = use_nn
        self.use_rise = use_rise
        self.gains_set = np.empty((len(GAIN_NAMES), n))  # as the parameters set them
        self.gains = np.empty((len(GAIN_NAMES), n))  # in force: k2 paced (:meth:`pace`); the kernels share it
        margin = float(params["timing.k2_interval_margin"])
        if 0.0 < margin < 1.0:
            raise ConfigError("timing.k2_interval_margin", f"{margin} would scale k2 down at the full rate; "
                              "0 (off) or at least 1")
        self.pacing = K2Pacing(margin, self.dt)
        self._apply_gains(params)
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
        self.anti_windup = bool(params["anti_windup"])
        self.acceleration = AccelerationLowPass.of(params["acceleration.source"],
                                                   params["acceleration.filter_time_constant"], self.dt)
        self.clock = SampleClock(self.dt, params["timing.max_step"])
        self.reset()

    # -- parameters ------------------------------------------------------------------------
    def _apply_gains(self, p: dict[str, Any]) -> None:
        for row, name in enumerate(GAIN_NAMES):
            self.gains_set[row] = p[f"gains.{name}"]
        np.copyto(self.gains, self.gains_set)
        self.gains[_K2] *= self.pacing.scale

    def pace(self, interval: float) -> tuple[float, float]:
        """Set k2 in force for an update ``interval`` [s] of sample time after the previous one: scaled
        by ``min(1, timing.k2_interval_margin * period / h)``, ``h`` the smoothed interval.

        A command holds until the next one acts; held for several periods, the velocity loop's gain k2
        (hundreds of 1/s) times the hold passes its discrete stability bound. An interval within 1e-6
        of whole periods counts as them, and at most ``timing.max_step``: at one update a period ``h``
        is the period exactly and nothing changes (lockstep equals ``hydro-sim`` bit for bit).
        Returns the pacing before, for :meth:`unpace`."""
        pacing = self.pacing
        before = (pacing.interval, pacing.scale)
        if pacing.margin > 0.0:
            periods = round(interval / self.dt)
            if periods >= 1 and abs(interval - periods * self.dt) <= 1e-6 * self.dt * periods:
                interval = periods * self.dt
            pacing.interval += 0.2 * (min(max(interval, 0.0), self.clock.max_step) - pacing.interval)
            self._set_k2_scale(min(1.0, pacing.margin * self.dt / pacing.interval))
        return before

    def unpace(self, before: tuple[float, float]) -> None:
        """Put back the pacing :meth:`pace` returned (a rejected update)."""
        self.pacing.interval = before[0]
        self._set_k2_scale(before[1])

    def _set_k2_scale(self, scale: float) -> None:
        if scale != self.pacing.scale:
            self.pacing.scale = scale
            self.gains[_K2] = self.gains_set[_K2] * scale

    @property
    def gain_scale(self) -> float:
        """The factor k2 acts with (:meth:`pace`)."""
        return self.pacing.scale

    def gain(self, name: str) -> np.ndarray:
        """Current value of gain ``name`` (``k1`` ... ``beta2``; ValueError for another)."""
        row: np.ndarray = self.gains_set[GAIN_NAMES.index(name)]
        return row.copy()

    def set_gains(self, values: dict[str, Any]) -> None:
        """Change gains (``gains.k1`` ...) at run time; all are validated before any is applied."""
        specs = {s.name: s for s in GAIN_SPECS}
        current = {f"gains.{g}": self.gains_set[i].copy() for i, g in enumerate(GAIN_NAMES)}
        for key, value in values.items():
            if key not in specs:
                raise ConfigError(key, f"not a run-time gain of {self.name}; one of {', '.join(sorted(specs))}")
            current[key] = check_value(specs[key], value, self.n)
        if self.clock.previous is not None and self._retuned_from is None:
            self._retuned_from = self.gains.copy()  # the next update hands over from these (_hand_over)
        self._apply_gains(current)

    def reset(self) -> None:
        """Zero the integrals and the network weights."""
        n, p = self.n, self._nn_params
        self.w1 = AdaptiveWeights(n, self.net1.nodes, p["nn1.gamma"], p["nn1.weight_bound"], p["nn1.rate_bound"])
        self.w2 = AdaptiveWeights(n, self.net2.nodes, p["nn2.gamma"], p["nn2.weight_bound"], p["nn2.rate_bound"])
        self.integrals = np.zeros((2, n))  # alpha2s2 of eq. (30) [N, N*m], u_s2 of eq. (33) [N/s, N*m/s]
        self.delta_t1_hat = np.zeros(n)
        self._v_prev: np.ndarray | None = None
        self._a_filtered = np.zeros(n)
        self._signals = np.zeros((len(SIGNAL_NAMES), n))
        # what control() reads besides the period's inputs, packed once; the weights by reference
        hyd = self.hyd
        self._tables = LawTables(
            hydraulic_table(hyd.A1, hyd.A2, hyd.V01, hyd.V02, hyd.kt, hyd.Ct),
            np.array([hyd.ps, hyd.pr, hyd.beta, self.dt, self.net1.inv_2b2, self.net2.inv_2b2,
                      1.0 if self.anti_windup else 0.0]),
            network_arrays(self.net1.centres, self.net1.ranges, self.w1.W, self.w1.gamma, self.w1.bound,
                           self.w1.rate_bound),
            network_arrays(self.net2.centres, self.net2.ranges, self.w2.W, self.w2.gamma, self.w2.bound,
                           self.w2.rate_bound))
        # copies of the state advanced in place, taken before each update (put back if it is rejected)
        self._kept = (self.integrals.copy(), self.w1.W.copy(), self.w2.W.copy(), self._signals.copy())
        self._retuned_from = None
        self.clock.reset()
        self.pacing.interval, self.pacing.scale = self.dt, 1.0
        np.copyto(self.gains, self.gains_set)

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """Internal signals of the last update (copies), by name."""
        return {name: self._signals[i].copy() for i, name in enumerate(SIGNAL_NAMES)}

    @property
    def signal_array(self) -> np.ndarray:
        """The same signals as one ``(len(SIGNAL_NAMES), n)`` array (a view: copy to keep)."""
        return self._signals

    def _acceleration(self, q: np.ndarray, v: np.ndarray, S: np.ndarray, p1: np.ndarray, p2: np.ndarray,
                      dt: float, acceleration: np.ndarray | None = None) -> np.ndarray:
        """Estimate of ``y_ddot`` [rad/s^2] (``x2_dot``, not measured)."""
        if acceleration is not None:  # a state filter's model acceleration, through the same low-pass
            self._v_prev = None
            self._a_filtered = self._a_filtered + self.filter_gain(dt) * (acceleration - self._a_filtered)
            return self._a_filtered
        if self.acceleration.source == "model":
            # nominal model with the previous hat Delta_t1 (and, with RISE, the integral -alpha2s2,
            # which converges to the lumped torque uncertainty the model misses)
            lumped = self.delta_t1_hat - self.integrals[0] if self.use_rise else self.delta_t1_hat
            hyd, rb = self.hyd, self.rb
            a: np.ndarray = pin.aba(rb.model, rb.data, q, v, S * (hyd.A1 * p1 - hyd.A2 * p2) + lumped)
            return a.copy()
        # backward difference of the measured velocity through a first-order low-pass
        # over the real time since the previous sample; after a stall it restarts from its last output
        if self._v_prev is None or self.clock.gap:
            self._v_prev = v.copy()
        raw = (v - self._v_prev) / dt if not self.clock.gap else self._a_filtered
        self._v_prev = v.copy()
        self._a_filtered = self._a_filtered + self.filter_gain(dt) * (raw - self._a_filtered)
        return self._a_filtered

    def lumped_estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """The law's current estimate of the lumped uncertainties ``Delta_t1`` [N*m] and ``Delta_t2``
        [N/s, N*m/s for a motor]: the networks' estimates minus the RISE integrals that converge to
        what the networks miss (``alpha2s2`` of eq. 30 and ``u_s2`` of eq. 33 cancel them)."""
        d2_hat = self._signals[SIGNAL_NAMES.index("delta_t2_hat")]
        return self.delta_t1_hat - self.integrals[0], d2_hat - self.integrals[1]

    def set_sample_age(self, age: float) -> None:
        """A no-op: the law answers for the instant it is given (the compensation wrapper takes the age)."""

    # -- the compiled law's view (hydro_controller.fast) -------------------------------------
    def state_arrays(self) -> BacksteppingArrays:
        """The law's tables and state as the compiled law takes them, shared (:class:`BacksteppingArrays`)."""
        lk, tables = self.hyd.linkage, self._tables
        return BacksteppingArrays(self, self.rb, (lk.is_cylinder, lk.l1, lk.l2, lk.y0, lk.l0), self.gains,
                                  tables.hydraulics, tables.scalars, tables.net1, tables.net2, self.use_nn,
                                  self.use_rise, self.integrals, self._signals, self.acceleration.source == "model",
                                  self.acceleration.alpha)

    def pack(self, memory: np.ndarray, flag: np.ndarray) -> None:
        """The state the arrays do not share into the compiled law's ``memory`` ``(4, n)``: rows the
        previous velocity [rad/s], the filtered acceleration [rad/s^2], ``hat Delta_t1`` [N*m] (row 3
        is the compiled law's own), and ``flag`` ``(2,)``: a previous velocity is kept (1.0), row 3 is
        given for the next update (0.0 here)."""
        flag[0] = 0.0 if self._v_prev is None else 1.0
        flag[1] = 0.0
        if self._v_prev is not None:
            memory[0] = self._v_prev
        memory[1] = self._a_filtered
        memory[2] = self.delta_t1_hat

    def unpack(self, memory: np.ndarray, flag: np.ndarray) -> None:
        """What :meth:`pack` wrote, back into the law (after compiled updates advanced it)."""
        self._v_prev = memory[0].copy() if flag[0] > 0.0 else None
        self._a_filtered = memory[1].copy()
        self.delta_t1_hat = memory[2].copy()

    def filter_gain(self, dt: float) -> float:
        """The acceleration low-pass's gain over a step of ``dt`` [s] (the one-period value for one period)."""
        low_pass = self.acceleration
        gain: float = low_pass.alpha if dt == self.dt else dt / (low_pass.time_constant + dt)
        return gain

    @property
    def retune_pending(self) -> bool:
        """A run-time gain change waits for the next update to hand over from the old gains (the
        reference path does it: the compiled law does not)."""
        return self._retuned_from is not None

    # -- the law ---------------------------------------------------------------------------
    def update(self, t: float, state: Measurement, reference: ReferenceSample,
               valves: ValveState | None = None) -> np.ndarray:
        """Valve command for the sample at ``t`` [s] (eqs. 29-33); then the integrals and weights
        advance by the time since the previous sample, except on joints ``valves`` reports held."""
        hyd = self.hyd
        kept = self._kept  # the state as it is, should this update be rejected
        np.copyto(kept[0], self.integrals)
        np.copyto(kept[1], self.w1.W)
        np.copyto(kept[2], self.w2.W)
        np.copyto(kept[3], self._signals)
        replaced = (self.delta_t1_hat, self._v_prev, self._a_filtered, self.clock.previous, self.clock.gap)
        dt = self.clock.step(t)
        paced = None if self.paced_by_host else self.pace(dt)
        self._tables.scalars[3] = dt  # the integrals and weights advance by the real time since the last sample
        held = held_joints(valves, self.n)
        if held.any():
            frozen = (self.integrals[:, held].copy(), self.w1.W[held].copy(), self.w2.W[held].copy())
        q, v, p1, p2 = state.position, state.velocity, state.pressure_1, state.pressure_2
        xs, S, dS = hyd.linkage.kinematics(q)
        y_ddot = self._acceleration(q, v, S, p1, p2, dt, state.acceleration)
        if self._retuned_from is None:
            u = self._law(state, reference, xs, S, dS, y_ddot)
        else:
            u = self._hand_over(state, reference, xs, S, dS, y_ddot)
        if held.any():  # the plant holds these valves at null: nothing integrates, nothing winds up
            self.integrals[:, held], self.w1.W[held], self.w2.W[held] = frozen
        # the differentiator keeps this sample's velocity: an absurd one must not stay for the next (with the
        # valves saturated the anti-windup holds the integrals, which would otherwise have shown it)
        if not (sane(self._signals[STATE_ROWS]) and finite(u) and (self._v_prev is None or sane(self._v_prev))):
            bad = {name: self._signals[i].tolist() for i, name in enumerate(SIGNAL_NAMES)
                   if not sane(self._signals[i])}
            if self._v_prev is not None and not sane(self._v_prev):
                bad["velocity"] = self._v_prev.tolist()
            self._put_back(replaced)
            if paced is not None:
                self.unpace(paced)
            raise RejectedUpdateError(f"update at t = {t:.4f} s rejected, state kept: "
                                 + (f"non-finite or absurd {bad}" if bad else f"non-finite command {u.tolist()}"))
        self._retuned_from = None  # handed over (a rejected update hands over at the next)
        command: np.ndarray = np.clip(u, -1.0, 1.0)
        return command

    def _hand_over(self, state: Measurement, reference: ReferenceSample, xs: np.ndarray, S: np.ndarray,
                   dS: np.ndarray, y_ddot: np.ndarray) -> np.ndarray:
        """The update on the gains before a run-time change, then the integrals shifted so that the new
        gains ask for the same force (``alpha2``, eq. 30) and the same command (eq. 33) on this sample:
        the change acts from the next update without a step, as :meth:`start_bumpless` starts."""
        assert self._retuned_from is not None
        new = self.gains.copy()
        np.copyto(self.gains, self._retuned_from)
        u = self._law(state, reference, xs, S, dS, y_ddot)
        np.copyto(self.gains, new)
        if not self.use_rise:
            return u
        hyd = self.hyd
        q, v, p1, p2 = state.position, state.velocity, state.pressure_1, state.pressure_2
        scalars = self._tables.scalars
        signals, d1_hat, step = self._signals.copy(), self.delta_t1_hat, scalars[3]
        alpha2 = SIGNAL_NAMES.index("alpha2")
        scalars[3] = 0.0  # probes: nothing integrates
        self._law(state, reference, xs, S, dS, y_ddot)
        self.integrals[0] += S * (signals[alpha2] - self._signals[alpha2])  # eq. (30): the same alpha2
        probe = self._law(state, reference, xs, S, dS, y_ddot)
        # eq. (33): u = total / f1, f1 by the sign of total; u_s2 shifts the new total onto the old
        self.integrals[1] += (u * hyd.force_dynamics_terms(np.where(u == 0.0, 1.0, u), q, v, p1, p2)[0]
                              - probe * hyd.force_dynamics_terms(np.where(probe == 0.0, 1.0, probe), q, v, p1, p2)[0])
        np.copyto(self._signals, signals)
        self.delta_t1_hat, scalars[3] = d1_hat, step
        return u

    def _put_back(self, replaced: tuple[Any, ...]) -> None:
        """The state as it was before the update (the copies of ``_kept``, the replaced references)."""
        kept = self._kept
        np.copyto(self.integrals, kept[0])
        np.copyto(self.w1.W, kept[1])
        np.copyto(self.w2.W, kept[2])
        np.copyto(self._signals, kept[3])
        self.delta_t1_hat, self._v_prev, self._a_filtered, self.clock.previous, self.clock.gap = replaced

    def _law(self, state: Measurement, reference: ReferenceSample, xs: np.ndarray, S: np.ndarray, dS: np.ndarray,
             y_ddot: np.ndarray) -> np.ndarray:
        """Eqs. (29)-(33) (``control``): the unsaturated command; the integrals and weights advance by
        ``self._tables.scalars[3]`` seconds."""
        rb, g, tables = self.rb, self.gains, self._tables
        q, v, p1, p2 = state.position, state.velocity, state.pressure_1, state.pressure_2
        z1, z2, a_ref, z2_dot, a_ref_dot = errors(q, v, reference.position, reference.velocity,
                                                  reference.acceleration, reference.jerk, y_ddot, g[0], g[1])
        dtau_dq, dtau_dv, M = pin.computeRNEADerivatives(rb.model, rb.data, q, v, a_ref)
        tau_ref_dot = tau_ref_rate(dtau_dq, dtau_dv, M, v, y_ddot, a_ref_dot)
        u, self.delta_t1_hat = control(
            (q, v, p1, p2, xs, S, dS, y_ddot, z1, z2, z2_dot, rb.data.tau, tau_ref_dot), g, tables.hydraulics,
            tables.scalars, tables.net1, tables.net2, self.use_nn, self.use_rise, self.integrals, self._signals)
        return u

    def start_bumpless(self, t: float, state: Measurement, reference: ReferenceSample,
                       valves: ValveState | None, command: np.ndarray) -> None:
        """Set the RISE integrals so that the next ``update`` (at ``t``, on ``state`` and ``reference``)
        commands ``command`` (the valve command the plant applies now) instead of a jump.

        The network weights are kept (what they learned is a function of the state, still valid
        after a pause; a fresh law has them at zero). The differentiator restarts. ``alpha2s2`` (eq.
        30) is set so that ``z3 = 0``: the force the actuator produces now is the one the torque loop
        asks for, the difference being what the nominal model misses; ``u_s2`` (eq. 33) then takes up
        the rest of the command. Without the RISE integrals (C2, ``nn_only``) there is nothing to set:
        the join of the reference (:mod:`hydro_controller.recovery`) alone makes the start smooth.
        """
        self.clock.reset()
        self._v_prev = None
        self._a_filtered = np.zeros(self.n)
        if not self.use_rise:
            return
        hyd = self.hyd
        q, v, p1, p2 = state.position, state.velocity, state.pressure_1, state.pressure_2
        xs, S, dS = hyd.linkage.kinematics(q)
        x3 = hyd.A1 * p1 - hyd.A2 * p2
        alpha2 = self._signals[SIGNAL_NAMES.index("alpha2")]
        self._tables.scalars[3] = 0.0  # a probe: nothing integrates
        self.integrals[:] = 0.0
        for _ in range(2):  # twice: with acceleration.source model the estimate depends on alpha2s2
            self.integrals[1] = 0.0
            self._law(state, reference, xs, S, dS, self._first_acceleration(q, v, S, p1, p2, state))
            self.integrals[0] += S * (x3 - alpha2)  # eq. (30): alpha2 = x3, i.e. z3 = 0
        u = self._law(state, reference, xs, S, dS, self._first_acceleration(q, v, S, p1, p2, state))
        # eq. (33): u = total / f1, f1 by the sign of total (that of u); u_s2 shifts total to command f1
        f1_now = hyd.force_dynamics_terms(u, q, v, p1, p2)[0]
        wanted = np.clip(np.asarray(command, dtype=float), -1.0, 1.0)
        f1_wanted = hyd.force_dynamics_terms(np.where(wanted == 0.0, 1.0, wanted), q, v, p1, p2)[0]
        self.integrals[1] = wanted * f1_wanted - u * f1_now
        self.clock.reset()

    def _first_acceleration(self, q: np.ndarray, v: np.ndarray, S: np.ndarray, p1: np.ndarray, p2: np.ndarray,
                            state: Measurement) -> np.ndarray:
        """The ``y_ddot`` the first update after :meth:`start_bumpless` computes (the filters restarted):
        a state filter's acceleration through one step of the low-pass, the model's, or the restarted
        differentiator's 0."""
        if state.acceleration is not None:
            filtered: np.ndarray = self.acceleration.alpha * np.asarray(state.acceleration, dtype=float)
            return filtered
        if self.acceleration.source == "model":
            return self._acceleration(q, v, S, p1, p2, self.dt)
        return np.zeros(self.n)
