"""Build the controller a params file asks for (``controller_type``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_common.params import parse_params
from hydro_controller.base import Controller
from hydro_controller.compensation import CompensatedController
from hydro_controller.params import controller_specs
from hydro_controller.predictor import KalmanDesign, NominalPredictor
from hydro_controller.registry import LAWS, LawInputs
from hydro_model.common import joint_count
from hydro_model.hydraulics import HydraulicModel
from hydro_model.rigid_body import RigidBodyModel, resolve_urdf


def make_controller(values: dict[str, Any], controller_type: str | None = None, section: str = "controller",
                    wall_time: bool = False) -> Controller:
    """A controller from the flat parameters of the ``controller`` node (``/**`` merged in).

    ``controller_type`` overrides the parameter of that name. ``wall_time``: for a node on the
    machine's clock (realtime), where ``timing.delay_source`` applies and ``y_ddot`` is estimated as
    ``acceleration.realtime_source`` says; otherwise (lockstep, hydro-sim) the delay is the nominal
    one and the estimate ``acceleration.source``'s. Raises :class:`~hydro_common.errors.ConfigError`
    naming the key at fault.
    """
    values = dict(values)
    if controller_type is not None:
        values["controller_type"] = controller_type
    n = joint_count(values)
    p = parse_params(controller_specs(), values, n, section)
    if wall_time:
        p["acceleration.source"] = p["acceleration.realtime_source"]
    measured = wall_time and p["timing.delay_source"] == "measured"
    dt = 1.0 / p["control_rate_hz"]
    kind = p["controller_type"]
    delay, valve_tau = p["timing.actuation_delay"], p["valve.time_constant"]
    rows = ("position", "velocity", "pressure", "pressure")
    noise = np.vstack([p[f"state_filter.{r}_noise"] for r in rows])
    filtered = bool(np.any(noise > 0.0))
    kalman = KalmanDesign(np.maximum(noise, 1e-12), np.vstack([p[f"state_filter.{r}_model_error"] for r in rows]),
                          np.vstack([p["state_filter.torque_drift"], p["state_filter.force_rate_drift"]]))
    compensate = delay > 0.0 or bool(np.any(valve_tau > 0.0)) or filtered or measured
    entry = LAWS[kind]  # the name is one of them: parse_params checked it
    rb: RigidBodyModel | None = None
    hyd: HydraulicModel | None = None
    if entry.needs_model or compensate:  # the prediction runs the nominal model too
        rb = RigidBodyModel(resolve_urdf(p["robot_description_file"]), p["joint_names"], p["payload.mass"],
                            p["payload.frame"])
        hyd = HydraulicModel(values, n, section)
    law: Controller = entry.build(LawInputs(kind, p, n, dt, rb if entry.needs_model else None,
                                            hyd if entry.needs_model else None))
    if compensate:
        assert rb is not None and hyd is not None
        predictor = NominalPredictor(rb, hyd, delay, valve_tau, dt, p["timing.observer_time_constant"],
                                     kalman if filtered else None)
        compensated = CompensatedController(law, predictor, valve_tau, p["valve.compensation_time_constant"],
                                            p["timing.prediction_estimates"])
        compensated.takes_sample_age = measured
        compensated.compiled_updates = wall_time  # the node on the wall clock: the compiled law where it covers it
        law = compensated
    law.uses_valve_states = p["valve_states.use"]
    return law
