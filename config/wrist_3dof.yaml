# The paper's scenario (section 5): the 3-DOF heavy-duty hydraulic wrist, eq. (43) disturbances,
# eq. (44) reference, 40 s at 1 kHz. ROS 2 params-file form: `--ros-args --params-file` loads it.
#
#   /**         what every node knows exactly: joints, rate, reference, actuator geometry, valves
#   plant       the plant's truth the controller does not know: payload, oil, friction, disturbances
#   controller  the controller's nominal model and gains
#
# Where the values come from: the paper takes its wrist's parameters from a reference [18] it does
# not give, so these are plausible heavy-duty values. Supply 21 MPa and bulk modulus ~700 MPa;
# joint 1 a low-speed high-torque motor of 628 cm^3/rev (1e-4 m^3/rad); joints 2, 3 cylinders of
# 40 mm bore / 25 mm rod (A1 = 1.257e-3 m^2, A2 = 7.66e-4 m^2) on a 0.5 m / 0.15 m linkage; valves
# of ~38 L/min (motor) and ~7 L/min (cylinders) at 10 MPa drop. Chamber dead volumes include hoses.
/**:
  ros__parameters:
    joint_names: [joint1, joint2, joint3]
    control_rate_hz: 1000.0
    robot_description_file: ""          # empty: hydro_plant's urdf/wrist_3dof.urdf
    reference:                          # eq. (44)
      kind: paper_sine
      amplitude: [0.25, 0.20, 0.25]     # rad
      frequency: 0.5                    # rad/s
      ramp_rate: 0.01                   # 1/s^3, start-up ramp 1 - exp(-0.01 t^3)
      offset: [0.0, 0.0, 0.0]           # rad
    actuator:
      kind: [motor, cylinder, cylinder]
      area_1: [1.0e-4, 1.257e-3, 1.257e-3]    # m^3/rad (motor), m^2 (cylinders)
      area_2: [1.0e-4, 7.66e-4, 7.66e-4]
      volume_1: [1.5e-3, 1.5e-4, 1.5e-4]      # m^3, V01 of eq. (3)
      volume_2: [1.5e-3, 3.5e-4, 3.5e-4]      # m^3, V02 of eq. (3)
      l1: [0.0, 0.5, 0.5]                     # m
      l2: [0.0, 0.15, 0.15]                   # m
      y0: [0.0, 1.5708, 1.5708]               # rad
      l0: [0.0, 0.38, 0.38]                   # m, shorter than the length at the lower joint limit
    valve:
      flow_gain: [2.0e-7, 3.8e-8, 3.8e-8]     # m^3/(s sqrt(Pa)) at u = 1
    hydraulics:
      supply_pressure: 21.0e+6                 # Pa
      return_pressure: 0.5e+6                  # Pa

plant:
  ros__parameters:
    payload:
      mass: 10.0                              # kg at tool_flange; the controller assumes 0
      frame: tool_flange
    hydraulics:
      bulk_modulus: 600.0e+6                   # Pa: entrained air, below the nominal 700 MPa
      leakage_coefficient: [2.0e-12, 5.0e-13, 5.0e-13]   # m^3/(s Pa)
    friction:
      viscous: [200.0, 150.0, 100.0]          # N m s/rad
      coulomb: [50.0, 40.0, 30.0]             # N m
      smoothing_velocity: 0.01                # rad/s
    valve:
      time_constant: [0.0, 0.0, 0.0]          # s; Assumption 1: proportional valves
      natural_frequency: [0.0, 0.0, 0.0]      # rad/s; > 0: second-order servo valve (docs/plant_truth.md)
      damping: [0.7, 0.7, 0.7]                # of the second-order valve
    actuation:
      delay: 0.0                              # s; the command of the sample at t_k acts from t_k + delay
    sensors:                                  # ideal by default: joint_states is the truth
      position_resolution: [0.0, 0.0, 0.0]    # rad, encoder step
      position_noise: [0.0, 0.0, 0.0]         # rad, std
      velocity_noise: [0.0, 0.0, 0.0]         # rad/s, std
      pressure_noise: [0.0, 0.0, 0.0]         # Pa, std (each chamber)
      seed: 0
    load_holding:                             # the safety layer's valves (docs/safety.md)
      enabled: true
      internal_leakage_share: [0.1, 0.002, 0.002]   # of the leakage, inside the actuator: motor, piston seals
      brake_torque: [2500.0, 0.0, 0.0]        # N m: joint 1's spring-applied holding brake
      rod_clamp_force: [0.0, 32000.0, 32000.0]  # N: rod clamps on the cylinders (joints 2, 3)
      engage_time: [0.1, 0.1, 0.1]            # s: brake and clamps at full capacity 0.1 s after the lock
    end_stops: true                           # the URDF's joint limits are mechanical stops (stroke ends)
    integration:
      substeps: 2
    initial:
      position: [0.0, 0.0, 0.0]               # rad
      pressure_2: [5.0e+6, 5.0e+6, 5.0e+6]       # Pa; p1 balances the load
    disturbance:                              # eq. (43)
      enabled: true
      torque_offset: [50.0, 50.0, 50.0]       # N m
      torque_reference_velocity_gain: [1.0, 1.0, 1.0]   # the x1d_dot term
      force_rate_amplitude: [2.0e+4, 1.0e+4, 1.0e+4]       # N m/s (motor), N/s (cylinders)
      force_rate_frequency: [0.5, 0.5, 0.5]             # rad/s

controller:
  ros__parameters:
    controller_type: mrbfnn_rise              # mrbfnn_rise (C1), feedback_linearization (C2),
                                              # rise_only, nn_only, pid
    payload:
      mass: 0.0                               # kg: the controller does not know the payload
    hydraulics:
      bulk_modulus: 700.0e+6                  # Pa, nominal
      leakage_coefficient: [1.0e-12, 2.5e-13, 2.5e-13]  # m^3/(s Pa), nominal
    gains:                                    # section 5, C1 (C2 uses the same)
      k1: [60.0, 20.0, 20.0]
      k2: [500.0, 800.0, 500.0]
      k3: [60.0, 80.0, 80.0]
      kr1: [4.0, 5.0, 4.0]
      kr2: [10.0, 5.0, 10.0]
      ks: [10.0, 5.0, 10.0]
      beta1: [8.0, 2.0, 1.0]
      beta2: [1000.0, 100.0, 150.0]
    nn1:                                      # H = 16; Gamma_1: not the paper's, see below
      nodes: 16
      grid: [4, 2, 2]
      # Departs from the paper's Gamma_1 = 25 (and width 1) on joint 1: with the paper's rates the
      # networks stay near zero and the RISE integrals do all the work (rise_only equals C1 to 1 %).
      # A fast, wide network 1 on joint 1 beats rise_only there by 32-44 % and keeps every in-process
      # robustness row, valve chatter included; faster (2500) or on the cylinder joints it loses rows
      # (docs/robustness.md, "The networks", has the sweep). The paper's: gamma [25, 25, 25], width 1.
      gamma: [1000.0, 25.0, 25.0]
      width: 4.0
    nn2:                                      # L = 12, Gamma_2 = 20
      nodes: 12
      gamma: [20.0, 20.0, 20.0]
    pid:                                      # tuned by a sweep on this scenario (README)
      kp: [30.0, 10.0, 10.0]                  # 1/rad
      ki: [400.0, 10.0, 10.0]                 # 1/(rad s)
      kd: [3.0, 0.0, 0.0]                     # s/rad; derivative action destabilises joints 2, 3
      velocity_feedforward: [0.18, 1.7, 1.7]  # s/rad: 1 / (no-load speed at u = 1)
      integral_limit: [1.0, 0.5, 0.5]
    acceleration:                             # y_ddot for network 1 and alpha2_dot
      source: differentiated                  # lockstep and hydro-sim
      realtime_source: model                  # the nodes on the wall clock: see docs/robustness.md, "Short holds"
      filter_time_constant: 0.002             # s
    timing:
      delay_source: measured                  # wall clock: each command's own delay (lockstep: the nominal one)
      k2_interval_margin: 1.0                 # k2 times the interval between updates kept at k2 times the period
