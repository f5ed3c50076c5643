"""Parameters of the controllers (the ``controller`` section of a params file)."""

from __future__ import annotations

from hydro_common.params import PER_JOINT, ParamSpec
from hydro_controller.registry import law_names
from hydro_model.common import COMMON_SPECS
from hydro_model.hydraulics import GEOMETRY_SPECS, OIL_SPECS

#: The laws ``controller_type`` may name (:data:`~hydro_controller.registry.LAWS`) when this was imported.
CONTROLLER_TYPES = law_names()


#: Run-time tunables are bounded to this many times the largest value of the paper's (or the tuned) set:
#: finite but huge gains froze lockstep (k1 = 1e308) or drove joints past their velocity limits.
GAIN_HEADROOM = 100.0


def _gain(name: str, what: str, unit: str, paper_max: float) -> ParamSpec:
    return ParamSpec(f"gains.{name}", float, what, unit, length=PER_JOINT, low=0.0, high=GAIN_HEADROOM * paper_max)


#: Gains of eqs. (29)-(33); run-time changeable, each within 0 and 100x the paper's largest (section 5).
GAIN_SPECS: tuple[ParamSpec, ...] = (
    _gain("k1", "k1 of eq. (29)", "1/s", 60.0),
    _gain("k2", "k2 of eq. (29)", "1/s", 800.0),
    _gain("k3", "k3 of eq. (29)", "1/s", 80.0),
    _gain("kr1", "k_r1 of eq. (30)", "N*m*s/rad", 5.0),
    _gain("kr2", "k_r2 of eq. (33)", "1/s", 10.0),
    _gain("ks", "k_s of eq. (30)", "N*m*s/rad", 10.0),
    _gain("beta1", "beta_1 of eq. (30)", "N*m/s", 8.0),
    _gain("beta2", "beta_2 of eq. (33)", "N/s^2 (N*m/s^2 for a motor)", 1000.0),
)

NN_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("nn1.nodes", int, "H, nodes of network 1 (input chi = [1, y, y_dot, y_ddot])", low=1, default=16),
    ParamSpec("nn1.grid", int, "centres of network 1 on a grid: points along y, y_dot, y_ddot", length=3,
              low=1, default=[4, 2, 2]),
    ParamSpec("nn1.position_range", float, "network 1 normalisation of y (centres span +-range)", "rad",
              length=PER_JOINT, low=0.0, low_open=True, default=0.3),
    ParamSpec("nn1.velocity_range", float, "network 1 normalisation of y_dot", "rad/s", length=PER_JOINT,
              low=0.0, low_open=True, default=0.15),
    ParamSpec("nn1.acceleration_range", float, "network 1 normalisation of y_ddot", "rad/s^2",
              length=PER_JOINT, low=0.0, low_open=True, default=0.1),
    ParamSpec("nn1.width", float, "Gaussian width b of network 1, normalised units", low=0.0, low_open=True,
              default=1.0),
    ParamSpec("nn1.gamma", float, "Gamma_1 of eq. (23)", length=PER_JOINT, low=0.0, default=25.0),
    ParamSpec("nn1.weight_bound", float, "projection box of network 1 weights, |W| <= bound", "N*m",
              length=PER_JOINT, low=0.0, low_open=True, default=500.0),
    ParamSpec("nn1.rate_bound", float, "sat_M bound on the norm of dW1/dt", "N*m/s", length=PER_JOINT,
              low=0.0, low_open=True, default=1.0e4),
    ParamSpec("nn2.nodes", int, "L, nodes of network 2 (input y)", low=1, default=12),
    ParamSpec("nn2.position_range", float, "network 2 centres span +-range", "rad", length=PER_JOINT,
              low=0.0, low_open=True, default=0.3),
    ParamSpec("nn2.width", float, "Gaussian width b of network 2, normalised units", low=0.0, low_open=True,
              default=0.2),
    ParamSpec("nn2.gamma", float, "Gamma_2 of eq. (23)", length=PER_JOINT, low=0.0, default=20.0),
    ParamSpec("nn2.weight_bound", float, "projection box of network 2 weights", "N/s (N*m/s for a motor)",
              length=PER_JOINT, low=0.0, low_open=True, default=1.0e5),
    ParamSpec("nn2.rate_bound", float, "sat_M bound on the norm of dW2/dt", "N/s^2", length=PER_JOINT,
              low=0.0, low_open=True, default=1.0e6),
)

PID_SPECS: tuple[ParamSpec, ...] = (
    # bounded as the gains are: 100x the largest of the tuned set (config/wrist_3dof.yaml)
    ParamSpec("pid.kp", float, "proportional gain", "1/rad", length=PER_JOINT, low=0.0,
              high=GAIN_HEADROOM * 30.0, default=1.0),
    ParamSpec("pid.ki", float, "integral gain", "1/(rad*s)", length=PER_JOINT, low=0.0,
              high=GAIN_HEADROOM * 400.0, default=0.0),
    ParamSpec("pid.kd", float, "derivative gain (on the velocity error)", "s/rad", length=PER_JOINT, low=0.0,
              high=GAIN_HEADROOM * 3.0, default=0.0),
    ParamSpec("pid.velocity_feedforward", float, "valve command per unit reference velocity", "s/rad",
              length=PER_JOINT, low=0.0, high=GAIN_HEADROOM * 1.7, default=0.0),
    ParamSpec("pid.integral_limit", float, "anti-windup clamp of the integral term's contribution (1: the whole "
              "valve travel)", "1", length=PER_JOINT, low=0.0, high=1.0, default=0.5),
)

CONTROLLER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("acceleration.source", str, "how y_ddot (network 1 input, alpha2_dot) is estimated: "
              "'differentiated' measured velocity through a low-pass, or 'model' (nominal dynamics)",
              choices=("differentiated", "model"), default="differentiated"),
    ParamSpec("acceleration.realtime_source", str, "the same for a node on the machine's clock (realtime); lockstep "
              "and hydro-sim use acceleration.source. 'model': with the differentiated estimate, a short safe hold of "
              "the plant (a few periods of null valves) throws C1 into a full-travel chatter it keeps for seconds "
              "(docs/robustness.md, 'Short holds')", choices=("differentiated", "model"), default="model"),
    ParamSpec("acceleration.filter_time_constant", float, "low-pass of the differentiated velocity", "s",
              low=0.0, default=0.002),
    ParamSpec("timing.actuation_delay", float, "nominal delay from a sample to the instant its command acts; "
              "the command is computed for that instant (hydro_controller.compensation)", "s", low=0.0,
              high=1.0, default=0.0),
    ParamSpec("timing.delay_source", str, "nominal: every command acts timing.actuation_delay after its sample; "
              "measured (wall time; lockstep keeps nominal): each command's own delay, the age of its sample when "
              "the command goes out (on the stamps' clock, at most timing.max_step) plus what valve_states shows the "
              "commands take beyond it to act (hydro_controller.transport) plus timing.actuation_delay",
              choices=("nominal", "measured"), default="measured"),
    ParamSpec("valve_states.use", bool, "read the plant's valve_states: the measured spool position feeds the "
              "valve compensation, and a joint's integrals stop while the plant holds its valve at null",
              default=False),
    ParamSpec("timing.max_step", float, "longest time step the integrals, adaptive laws and differentiator take "
              "between two samples; a longer gap (a stall) counts as this much", "s", low=0.0, low_open=True,
              default=0.01),
    ParamSpec("timing.k2_interval_margin", float, "backstepping laws: k2 acts scaled by min(1, margin * "
              "period / h), h the interval between the samples the law answers, smoothed over about 5 of them. "
              "A loaded machine answers only some samples, each command then acts for several periods, and k2 "
              "at its full value drives the arm into an oscillation between the valve stops "
              "(docs/robustness.md); 0: k2 as set, else at least 1", low=0.0, default=1.0),
    ParamSpec("timing.observer_time_constant", float, "time constant with which the delay prediction learns what "
              "its model misses from its own one-period prediction error; 0: off", "s", low=0.0, default=0.01),
    ParamSpec("timing.prediction_estimates", bool, "the delay prediction adds the law's estimate of the lumped "
              "uncertainties to the nominal model", default=True),
    ParamSpec("valve.time_constant", float, "nominal first-order spool lag the command compensates; 0: "
              "proportional valve", "s", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("valve.compensation_time_constant", float, "time constant with which the compensated nominal "
              "spool approaches the law's spool position; 0: within one period", "s", low=0.0, default=0.0),
    *(ParamSpec(f"state_filter.{r}_noise", float, f"std of the {r} readings the state filter is designed for; "
                "0 on every joint and reading: no filter, the readings as they are", unit, length=PER_JOINT, low=0.0,
                default=0.0)
      for r, unit in (("position", "rad"), ("velocity", "rad/s"), ("pressure", "Pa"))),
    *(ParamSpec(f"state_filter.{r}_model_error", float, f"the nominal model's error on the {r} per sqrt(s)",
                f"{unit}/sqrt(s)", length=PER_JOINT, low=0.0, default=default)
      for r, unit, default in (("position", "rad", 1e-6), ("velocity", "rad/s", 1e-4), ("pressure", "Pa", 1e3))),
    ParamSpec("state_filter.torque_drift", float, "how fast the torque the nominal model misses wanders",
              "N*m/sqrt(s)", length=PER_JOINT, low=0.0, low_open=True, default=30.0),
    ParamSpec("state_filter.force_rate_drift", float, "how fast the force rate the nominal model misses wanders",
              "N/s/sqrt(s)", length=PER_JOINT, low=0.0, low_open=True, default=1.0e3),
    ParamSpec("anti_windup", bool, "where a joint's unsaturated valve command is beyond the valve's travel "
              "(|u| >= 1), its RISE integrals and network weights do not take a step that drives it further "
              "beyond (conditional integration); false: the paper's law, which has none", default=True),
    ParamSpec("controller_type", str, "control law", choices=CONTROLLER_TYPES, default="mrbfnn_rise"),
    ParamSpec("payload.mass", float, "nominal payload at payload.frame", "kg", low=0.0, default=0.0),
    ParamSpec("payload.frame", str, "URDF frame of the nominal payload", default="tool_flange"),
)


def controller_specs() -> tuple[ParamSpec, ...]:
    """Every parameter the controller reads, shared ones included."""
    from hydro_model.trajectories import REFERENCE_SPECS

    kind = ParamSpec("controller_type", str, "control law", choices=law_names(), default="mrbfnn_rise")
    own = tuple(kind if s.name == "controller_type" else s for s in CONTROLLER_SPECS)  # laws registered since
    return (COMMON_SPECS + own + GAIN_SPECS + NN_SPECS + PID_SPECS + GEOMETRY_SPECS + OIL_SPECS
            + REFERENCE_SPECS)
