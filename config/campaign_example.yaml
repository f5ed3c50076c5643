# The README's example campaign: C1 against C2 over a fleet's spread around the paper scenario.
#   .venv/bin/hydro-campaign --config config/wrist_3dof.yaml --spec config/campaign_example.yaml \
#       --out out/campaign_example
controllers: [mrbfnn_rise, feedback_linearization]
duration: 20.0                      # s per run; RMS after the 7 s start-up over the last 13 s
samples: 100                        # 100 draws x 2 controllers = 200 runs
seed: 2026
parameters:
  plant.payload.mass: {uniform: [0.0, 25.0]}                      # kg; the controller assumes 0
  plant.hydraulics.bulk_modulus: {uniform: [400.0e+6, 800.0e+6]}  # Pa; the controller assumes 700 MPa
  plant.friction.coulomb: {log_uniform: [10.0, 200.0]}             # N m, per joint
  plant.actuation.delay: {values: [0.0, 0.001, 0.002]}             # s: 0 to 2 control periods
  plant.valve.time_constant: {values: [0.0, 0.002, 0.005]}         # s, per joint
