# The README's example campaign: C1 against C2 over a fleet's spread around the paper scenario, on
# the compensated loop (the controller told the delay, its valve model 30 % off, the state filter).
#   .venv/bin/hydro-campaign --config config/wrist_3dof.yaml --spec config/campaign_example.yaml \
#       --out out/campaign_example
controllers: [mrbfnn_rise, feedback_linearization]
duration: 20.0                      # s per run; RMS after the 7 s start-up over the last 13 s
samples: 100                        # 100 draws x 2 controllers = 200 runs
seed: 2026
set:
  controller.valve_states.use: true                   # the lag inversion on the measured spool
  controller.gains.k2: [250.0, 400.0, 500.0]          # what the sensors afford (docs/robustness.md)
  plant.sensors.position_resolution: [5.99e-6, 5.99e-6, 5.99e-6]   # rad: 2^20 counts a turn
  # the state filter's residual force rate free to follow a fleet's payload and oil (default 1e3:
  # with it C1 loses joint 1 to C2 where a heavy payload meets soft oil, docs/campaigns.md)
  controller.state_filter.force_rate_drift: [1.0e+5, 1.0e+5, 1.0e+5]
parameters:
  plant.payload.mass: {uniform: [0.0, 25.0]}                      # kg; the controller assumes 0
  plant.hydraulics.bulk_modulus: {uniform: [400.0e+6, 800.0e+6]}  # Pa; the controller assumes 700 MPa
  plant.friction.coulomb: {log_uniform: [10.0, 200.0]}             # N m, per joint
  plant.actuation.delay: {values: [0.0, 0.0005, 0.001, 0.0015, 0.002]}  # s: 0 to 2 control periods
  controller.timing.actuation_delay: {values: [1.0], of: plant.actuation.delay}  # told the delay
  plant.valve.time_constant: {values: [0.0, 0.0025, 0.005, 0.0075, 0.010]}  # s, first-order, per joint
  controller.valve.time_constant: {uniform: [0.7, 1.3], of: plant.valve.time_constant}  # 30 % off
  plant.sensors.position_noise: {values: [1.0e-5, 3.0e-5]}         # rad, two sensor grades, per joint
  plant.sensors.velocity_noise: {values: [100.0], of: plant.sensors.position_noise}   # 1e-3 / 3e-3 rad/s
  plant.sensors.pressure_noise: {values: [5.0e+9], of: plant.sensors.position_noise}  # 0.05 / 0.15 MPa
  controller.state_filter.position_noise: {values: [1.0], of: plant.sensors.position_noise}
  controller.state_filter.velocity_noise: {values: [1.0], of: plant.sensors.velocity_noise}
  controller.state_filter.pressure_noise: {values: [1.0], of: plant.sensors.pressure_noise}
