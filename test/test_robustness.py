"""Issue 11, controller side: actuation-delay and valve-lag compensation, the integrals' time base.

Each closed-loop run is 10 s of the paper scenario: the start-up ramp is over by 7 s, and the
3 s after it include the velocity reversal at 3 pi s, where friction shows (a documented shorter
scenario than the 40 s of the README table, to keep the suite short).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from hydro_analysis.robustness import SENSORS, chatter, rows, sensor_compensation, state_filter
from hydro_analysis.sim import simulate, valve_state
from hydro_common.params_file import node_params
from hydro_common.signals import Measurement, ValveState
from hydro_controller.base import SampleClock
from hydro_controller.compensation import extrapolate_reference
from hydro_controller.factory import make_controller
from hydro_controller.transport import UntoldTransport
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure, truth

DURATION = 10.0
C1, C2 = "mrbfnn_rise", "feedback_linearization"


def rms(sections, kind: str, plant: dict | None = None, controller: dict | None = None) -> np.ndarray:
    """RMS error after start-up per joint [rad]; fails the test if the run diverges."""
    run = simulate(sections, kind, DURATION, overrides={"plant": plant or {}, "controller": controller or {}})
    return np.array([j["rms_after_startup"] for j in run.metrics()["joints"]])


@pytest.fixture(scope="module")
def ideal(paper_sections) -> dict[str, np.ndarray]:
    return {kind: rms(paper_sections, kind) for kind in (C1, C2)}


# -- the prediction ------------------------------------------------------------------------------

def test_reference_extrapolation_matches_the_reference_later(paper_sections):
    traj = trajectory_from_params(node_params(paper_sections, "trajectory"), 3)
    for t in (0.5, 3.0, 9.4):
        ahead = extrapolate_reference(traj.sample(t), 0.002)
        later = traj.sample(t + 0.002)
        assert np.allclose(ahead.position, later.position, rtol=0, atol=1e-10)
        assert np.allclose(ahead.velocity, later.velocity, rtol=0, atol=1e-8)


@pytest.mark.parametrize("delay", [0.002, 0.0005])
def test_prediction_with_the_true_model_is_the_plant(paper_sections, delay):
    # nominal model = plant truth (no payload, friction or disturbance, nominal oil): the state the
    # predictor gives for t + D, and the one it runs on to for the next sample (the new command
    # included when D is shorter than a period), equal the plant's
    sections = copy.deepcopy(paper_sections)
    ctrl = sections["controller"]
    sections["plant"].update({"payload.mass": 0.0, "hydraulics.bulk_modulus": ctrl["hydraulics.bulk_modulus"],
                              "hydraulics.leakage_coefficient": ctrl["hydraulics.leakage_coefficient"],
                              "friction.viscous": [0.0] * 3, "friction.coulomb": [0.0] * 3,
                              "disturbance.enabled": False, "actuation.delay": delay,
                              "valve.time_constant": [0.004] * 3})
    ctrl.update({"timing.actuation_delay": delay, "valve.time_constant": [0.004] * 3,
                 "timing.prediction_estimates": False, "timing.observer_time_constant": 0.0})
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    law = make_controller(node_params(sections, "controller"), C2)
    pred = law.predictor
    rng = np.random.default_rng(3)
    steps_ahead = round(delay / plant.control_period)
    predictions: dict[int, object] = {}
    ahead = None
    for k in range(60):
        t = k * plant.control_period
        got = measure(plant)
        want_list = [predictions.pop(k)] if k in predictions else []
        if ahead is not None:
            want_list.append(ahead)
        for want in want_list:
            assert np.allclose(want.position, got.position, rtol=0, atol=1e-9), (k, want.position, got.position)
            assert np.allclose(want.velocity, got.velocity, rtol=1e-6, atol=1e-9)
            assert np.allclose(want.pressure_1, got.pressure_1, rtol=1e-7, atol=1.0)
        u = np.clip(0.2 * rng.standard_normal(3), -1, 1)
        state, _ = pred.predict(t, got, np.zeros(3), np.zeros(3))
        if steps_ahead * plant.control_period == delay and k % 2 == 0:
            predictions[k + steps_ahead] = state
        pred.push(t + delay, u)
        n = 3
        x = pred.ahead
        ahead = Measurement(x[:n], x[n:2 * n], np.zeros(n), x[2 * n:3 * n], x[3 * n:4 * n])
        plant.step(u)


# -- delay ---------------------------------------------------------------------------------------

def delayed(delay: float) -> tuple[dict, dict]:
    return {"actuation.delay": delay}, {"timing.actuation_delay": delay}


def test_delay_1ms_compensated_c1_within_2x_of_no_delay_and_half_of_c2(paper_sections, ideal):
    plant, ctrl = delayed(0.001)
    c1, c2 = rms(paper_sections, C1, plant, ctrl), rms(paper_sections, C2, plant, ctrl)
    assert np.all(c1 <= 2.0 * ideal[C1]), (c1, ideal[C1])  # measured 1.00x (0.023 / 0.024 / 0.233 mrad)
    assert np.all(c1 <= 0.5 * c2), (c1, c2)  # measured 0.07-0.21


@pytest.mark.parametrize("delay", [0.0005, 0.002])
def test_delay_compensated_c1_at_most_half_of_c2(paper_sections, delay):
    plant, ctrl = delayed(delay)
    c1, c2 = rms(paper_sections, C1, plant, ctrl), rms(paper_sections, C2, plant, ctrl)
    assert np.all(c1 < 1e-3), c1  # stable: uncompensated, 1 ms gives several mrad on joints 2 and 3
    assert np.all(c1 <= 0.5 * c2), (c1, c2)  # measured 0.21 / 0.07 / 0.10 at 2 ms


def test_uncompensated_delay_is_what_the_compensation_removes(paper_sections, ideal):
    # the failure the compensation fixes, measured the same way: 1 ms of delay, nominal delay 0
    c1 = rms(paper_sections, C1, {"actuation.delay": 0.001})
    assert np.all(c1[1:] > 20.0 * ideal[C1][1:]), (c1, ideal[C1])


def varying_delay_rms(sections, nominal: float | None) -> np.ndarray:
    """C1's RMS error after start-up [rad] with a delay that changes as a loaded realtime loop's does:
    episodes (about 0.1 s each) of 0.7 ms and of 1.9 ms, +-0.15 ms of jitter on each command. The law
    is told the nominal ``nominal`` [s], or (None) each command's own delay, as the realtime
    controller node measures it (``timing.delay_source`` measured: the age of the sample when its
    command goes out)."""
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    traj = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    values = dict(node_params(sections, "controller"))
    # the node's law on the wall clock (measured delays), with the lockstep estimate of y_ddot: the delay alone
    values.update({"timing.actuation_delay": 0.0, "timing.delay_source": "measured",
                   "acceleration.realtime_source": values.get("acceleration.source", "differentiated")}
                  if nominal is None else {"timing.actuation_delay": nominal})
    law = make_controller(values, C1, wall_time=nominal is None)
    dt, steps = plant.control_period, round(DURATION / plant.control_period)
    rng = np.random.default_rng(3)
    level: list[float] = []
    high = False
    while len(level) < steps:
        level += [1.9e-3 if high else 0.7e-3] * max(1, int(rng.exponential(100)))
        high = not high
    errors, last = [], -1.0
    for k in range(steps):
        t = k * dt
        delay = max(level[k] + rng.uniform(-0.15e-3, 0.15e-3), last - t + 1e-6)  # in the order sent
        last = t + delay
        if nominal is None:
            law.set_sample_age(delay)
        plant.command(law.update(t, measure(plant), traj.sample(t)), after=delay)
        plant.advance()
        if t >= 7.0:
            errors.append(measure(plant).position - traj.sample(t + dt).position)
    return np.sqrt(np.mean(np.square(errors), axis=0))


def test_a_varying_delay_is_compensated_with_each_commands_own_delay(paper_sections, ideal):
    # a realtime run's delay varied from 0.6 to 2.8 ms: with a nominal delay C1 fell into the
    # full-travel chatter of an uncompensated delay (3.1 / 12.9 mrad on joints 2 and 3 in-process),
    # with the measured one it tracked as in lockstep (0.047 / 0.17)
    measured, nominal = varying_delay_rms(paper_sections, None), varying_delay_rms(paper_sections, 1.0e-3)
    assert np.all(measured <= 2.0 * ideal[C1]), (measured, ideal[C1])  # measured 1.00x
    assert np.all(nominal[1:] > 5.0 * measured[1:]), (nominal, measured)  # measured 90x / 30x


def unseen_transport_max(sections, extra: float, seed: int, reports: bool = False, spikes: float = 0.0
                         ) -> np.ndarray:
    """C1's largest error after 2 s of 6 [rad] on the wall clock when each command's delay is its
    sample's age (1.2 ms +-0.6 ms, a tail of 5 % exponential with 1 ms mean), which the law is told,
    plus a transport it is not told: ``extra`` [s] in episodes of about 0.1 s, none between them (a
    loaded host's publish and delivery), or with ``spikes`` > 0 that share of single commands late
    by 0.5-1 ``extra``. With ``reports`` the law is also told what the plant's report of the command
    acting at the sample before shows (the controller node's ``valve_states``, UntoldTransport)."""
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    traj = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    law = make_controller(node_params(sections, "controller"), C1, wall_time=True)
    dt, steps = plant.control_period, 6000
    rng = np.random.default_rng(seed)
    level: list[float] = []
    high = False
    if spikes > 0.0:
        level = [rng.uniform(0.5, 1.0) * extra if rng.uniform() < spikes else 0.0 for _ in range(steps)]
    while len(level) < steps:
        level += [extra if high else 0.0] * max(1, int(rng.exponential(100)))
        high = not high
    transport = UntoldTransport(dt) if reports else None
    report: tuple[int, np.ndarray] | None = None
    worst, last = np.zeros(plant.n), -1.0
    for k in range(steps):
        t = k * dt
        if transport is not None:
            if report is not None:
                transport.report(*report, np.zeros(plant.n))
            report = (k * round(dt * 1e9), plant.applied_command)  # taken at the next sample
        age = 1.2e-3 + rng.uniform(-0.6e-3, 0.6e-3) + (rng.exponential(1e-3) if rng.uniform() < 0.05 else 0.0)
        delay = max(age + level[k], last - t + 1e-6)  # in the order sent
        last = t + delay
        law.set_sample_age(age + (transport.extra_s(k * round(dt * 1e9)) if transport is not None else 0.0))
        u = law.update(t, measure(plant), traj.sample(t))
        if transport is not None:
            transport.sent(round((t + age) * 1e9), u)
        plant.command(u, after=delay)
        plant.advance()
        if t >= 2.0:
            worst = np.maximum(worst, np.abs(measure(plant).position - traj.sample(t + dt).position))
    return worst


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_transport_the_law_is_not_told_of_up_to_2_ms_does_not_start_an_oscillation(paper_sections, seed):
    # with the prediction's observer at 5 ms, 2 ms episodes put 5 of 6 seeds into the oscillation
    # between the valve stops (12-15 mrad on joint 3); at the default 10 ms none (1.05 mrad)
    worst = unseen_transport_max(paper_sections, 2.0e-3, seed)
    assert np.all(worst < 3e-3), worst


@pytest.mark.parametrize("seed", [1, 4])
def test_the_plants_reports_tell_the_law_a_transport_of_4_ms_and_no_single_late_command(paper_sections, seed):
    # 4 ms episodes: 17.2 and 22.0 mrad on joint 3 without the reports (2.5 ms: 13-17 in 6 of 6 seeds); with them
    # 1.03-1.09 mrad in 6 of 6, the ideal loop's 1.05. Telling each late command (the largest bound of
    # the last 8 reports) put 1 of 6 seeds into the oscillation with 3 % of single commands late by
    # 2-4 ms; telling only a lateness two reports agree on, none with 10 % (6 of 6 at 1.04-1.05)
    told = unseen_transport_max(paper_sections, 4.0e-3, seed, reports=True)
    assert np.all(told < 3e-3), told
    spikes = unseen_transport_max(paper_sections, 4.0e-3, seed, reports=True, spikes=0.1)
    assert np.all(spikes < 3e-3), spikes


# -- valves --------------------------------------------------------------------------------------

VALVE_CONTROLLER = {"valve_states.use": True, "acceleration.filter_time_constant": 0.001}


@pytest.mark.parametrize("tau", [0.002, 0.005, 0.010])
def test_valve_lag_with_nominal_30_percent_off(paper_sections, ideal, tau):
    plant = {"valve.time_constant": [tau] * 3}
    over = {**VALVE_CONTROLLER, "valve.time_constant": [1.3 * tau] * 3}
    under = {**VALVE_CONTROLLER, "valve.time_constant": [0.7 * tau] * 3}
    c1_over, c1_under = rms(paper_sections, C1, plant, over), rms(paper_sections, C1, plant, under)
    c2 = rms(paper_sections, C2, plant, over)
    pid = rms(paper_sections, "pid", plant, over)
    for c1 in (c1_over, c1_under):
        assert np.all(c1 <= 3.0 * ideal[C1]), (c1, ideal[C1])  # measured equal to the ideal valve
        assert np.all(c1 <= 0.5 * c2), (c1, c2)
    assert np.all(pid < 0.02), pid  # no controller diverges


# -- everything together ------------------------------------------------------------------------

def test_delay_valves_and_sensors_together_compensated(paper_sections, ideal):
    # hydro-robustness's "all together" row: 1 ms delay, 5 ms valves, the sensors, and every
    # compensation; the state filter is what keeps joints 2 and 3 (without it 4.2 / 18.7 mrad)
    plant, ctrl = rows(3)["all together"]
    c1, c2 = rms(paper_sections, C1, plant, ctrl), rms(paper_sections, C2, plant, ctrl)
    assert np.all(c1 <= 4.0 * ideal[C1]), (c1, ideal[C1])  # measured 0.046 / 0.063 / 0.17 mrad
    assert np.all(c1 <= 0.5 * c2), (c1, c2)


# -- time ----------------------------------------------------------------------------------------

def test_sample_clock_counts_skipped_samples_and_caps_a_stall():
    clock = SampleClock(0.001, 0.01)
    assert clock.step(5.0) == 0.001  # first sample: one period
    assert clock.step(5.0 + 0.001) == 0.001
    assert clock.step(5.0 + 0.003) == 0.002  # one sample skipped: two periods, exactly
    assert clock.step(5.0 + 0.0035) == pytest.approx(0.0005)  # off the grid: the real difference
    assert clock.step(7.0) == 0.01 and clock.gap  # a stall: one capped step, the differentiator restarts
    assert clock.step(7.001) == 0.001 and not clock.gap


def paused_run(sections, kind: str, report: bool, pause=(8.0, 8.02), duration=9.0, anti_windup: bool = False):
    """The loop of hydro-sim with the valves held at null over ``pause`` [s]; with ``report`` the
    controller is told (valve_states: applied 0, locked), else it is not. The law without its
    anti-windup by default, so the report is all that differs (test_anti_windup has the other)."""
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    traj = trajectory_from_params(node_params(sections, "trajectory"), 3)
    law = make_controller({**node_params(sections, "controller"), "valve_states.use": True,
                           "anti_windup": anti_windup}, kind)
    dt = plant.control_period
    out: dict[str, list[np.ndarray]] = {"u": [], "integrals": [], "error": []}
    for k in range(round(duration / dt)):
        t = k * dt
        holding = pause[0] <= t < pause[1]
        valves: ValveState | None = valve_state(plant)
        if holding:
            valves = ValveState(plant.spool, np.zeros(3), np.ones(3)) if report else None
        meas, ref = measure(plant), traj.sample(t)
        u = law.update(t, meas, ref, valves)
        out["error"].append(meas.position - ref.position)
        out["u"].append(u.copy())
        out["integrals"].append(law.integrals.copy())
        plant.step(np.zeros(3) if holding else u)
    return {k: np.array(v) for k, v in out.items()}


def test_integrals_stop_while_the_valves_are_held(paper_sections):
    held = paused_run(paper_sections, C1, report=True)
    blind = paused_run(paper_sections, C1, report=False)
    start, end = 8000, 8020
    # reported: nothing integrates during the pause
    assert np.array_equal(held["integrals"][start], held["integrals"][end - 1])
    # not reported: the RISE integrals wind up against the held valves
    wound = np.abs(blind["integrals"][end - 1] - blind["integrals"][start])
    assert np.all(wound > 1.0), wound  # measured 1.9-9 N*m on alpha2s2 alone in 20 ms
    # so the reported pause recovers sooner: joints 2 and 3, 0.1-0.2 s after it (measured 0.2x, 0.2x)
    late_held = np.abs(held["error"][end + 100:end + 200]).max(0)
    late_blind = np.abs(blind["error"][end + 100:end + 200]).max(0)
    assert np.all(late_held[1:] < 0.5 * late_blind[1:]), (late_held, late_blind)


# -- sensors -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def noisy(paper_sections) -> dict[str, object]:
    """The issue's sensors: C1 and C2 compensated for them (the state filter and k2 halved on joints 1
    and 2), C1 with the filter and the paper's gains, and C1, C2 on the readings as they are."""
    plant = {k: [v] * 3 for k, v in SENSORS.items()}
    runs = {kind: simulate(paper_sections, kind, DURATION,
                           overrides={"plant": plant, "controller": sensor_compensation(3)}) for kind in (C1, C2)}
    runs["filter"] = simulate(paper_sections, C1, DURATION, overrides={"plant": plant, "controller": state_filter(3)})
    runs["raw"] = simulate(paper_sections, C1, DURATION, overrides={"plant": plant})
    runs["raw C2"] = simulate(paper_sections, C2, DURATION, overrides={"plant": plant})
    return runs


def _rms(run) -> np.ndarray:
    return np.array([j["rms_after_startup"] for j in run.metrics()["joints"]])


def test_sensor_noise_c1_at_most_half_of_c2(noisy, ideal):
    c1, c2 = _rms(noisy[C1]), _rms(noisy[C2])
    assert np.all(c1 <= 0.5 * c2), (c1, c2)  # measured 0.20 / 0.05 / 0.04
    # the lower k2 costs some tracking: measured 0.046 / 0.064 / 0.17 mrad, 2.0 / 2.7 / 0.74x the ideal
    assert np.all(c1 <= 4.0 * ideal[C1]), (c1, ideal[C1])
    f1 = _rms(noisy["filter"])  # the filter alone, paper gains: measured 0.024 / 0.034 / 0.17 mrad
    assert np.all(f1 <= 2.0 * ideal[C1]), (f1, ideal[C1])
    raw1, raw2 = _rms(noisy["raw"]), _rms(noisy["raw C2"])
    assert np.all(raw1 <= 0.5 * raw2), (raw1, raw2)  # without the filter too: measured 0.21 / 0.07 / 0.10


def test_state_filter_cuts_the_valve_chatter(noisy):
    raw = chatter(noisy["raw"].t, noisy["raw"].series["command"])
    filtered = chatter(noisy["filter"].t, noisy["filter"].series["command"])
    assert np.all(raw > 0.05), raw  # the failure the filter addresses: measured 0.34 / 0.34 / 0.087
    # measured 0.028 / 0.027 / 0.0074, a twelfth of the raw readings' chatter
    assert np.all(filtered < 0.06) and np.all(filtered < 0.25 * raw), (filtered, raw)


def test_state_filter_estimate_beats_the_readings(paper_sections):
    # the estimate the law runs on is closer to the truth than the readings, velocity and pressures
    sections = copy.deepcopy(paper_sections)
    sections["plant"].update({k: [v] * 3 for k, v in SENSORS.items()})
    sections["controller"].update(state_filter(3))
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    traj = trajectory_from_params(node_params(sections, "trajectory"), 3)
    law = make_controller(node_params(sections, "controller"), C1)
    dt = plant.control_period
    err_v, err_read = [], []
    for k in range(3000):
        t = k * dt
        true, meas = truth(plant), measure(plant)
        u = law.update(t, meas, traj.sample(t))
        if k >= 1000:
            err_v.append(law.predictor.estimate[3:6] - true.velocity)
            err_read.append(meas.velocity - true.velocity)
        plant.step(u)
    est, read = np.sqrt(np.mean(np.square(err_v), 0)), np.sqrt(np.mean(np.square(err_read), 0))
    assert np.all(est < 0.8 * read), (est, read)  # measured 0.34 / 0.39 / 0.72 of the sensor's 1e-3 rad/s


def test_sensor_noise_does_not_chatter_the_valves(noisy):
    # the criterion, C1 and C2 alike: measured 0.015 / 0.011 / 0.0055 (C2 the same to 2 digits)
    for kind in (C1, C2):
        run = noisy[kind]
        assert np.all(chatter(run.t, run.series["command"]) < 0.02), kind
