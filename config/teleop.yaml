# teleop_ndob_ros parameters: a ROS 2 params file (usable with --ros-args --params-file).
# The base sections are the paper's Section VI values: the `paper` scenario.
# Units are in the names (_m, _kg, _rad, _s, _Nm, _hz). Matrices are flat, row-major.
# Named scenarios follow at the end as /scenario/<name>/<node> sections (no real node lives in
# namespace /scenario, so ROS ignores them); /scenario/<name>/all overrides shared values.

/**:
  ros__parameters:
    rate_hz: 1000.0
    timing: lockstep
    joints: [joint1, joint2]
    master_joints: [master_joint1, master_joint2]
    start_time_s: 1.0
    duration_s: 60.0
    t_from_s: 10.0

human_force:
  ros__parameters:
    force.kind: paper            # eq. (45): F_H = [0.2 cos(0.5 t), 2 sin(0.5 t)] N

master_sim:
  ros__parameters:
    arm.l1_m: 0.6
    arm.l2_m: 0.6
    arm.m1_kg: 2.0
    arm.m2_kg: 2.0
    arm.J1_kgm2: 0.06            # m l^2 / 12
    arm.J2_kgm2: 0.06
    arm.payload_kg: 0.0
    arm.friction_Nms_per_rad: [0.0, 0.0]
    arm.gravity_mps2: 0.0        # horizontal plane
    q0_rad: [0.0, 1.5707963267948966]
    qd0_rad_s: [0.0, 0.0]
    substeps: 1
    start_from_slave: false      # run --slave external sets it: start where the robot is
    home: false                  # run --home: move the slave home first
    home_q_rad: [0.0, 1.5707963267948966]
    home_speed_rad_s: 0.2

slave_sim:
  ros__parameters:
    arm.l1_m: 0.6
    arm.l2_m: 0.6
    arm.m1_kg: 2.0
    arm.m2_kg: 2.0
    arm.J1_kgm2: 0.06
    arm.J2_kgm2: 0.06
    arm.payload_kg: 30.0         # the paper's load at the slave end-effector
    arm.friction_Nms_per_rad: [0.0, 0.0]
    arm.gravity_mps2: 0.0
    q0_rad: [0.0, 1.5707963267948966]
    qd0_rad_s: [0.0, 0.0]
    substeps: 1
    disturbance.kind: paper      # eq. (47): d = [10 + 20 sin(0.1 t), 50 + 20 sin(2 t)] N m
    torque_limit_Nm: [1000.0, 1000.0]
    command_timeout_s: 0.05
    watchdog_damping_Nms_per_rad: [50.0, 50.0]   # brake when commands stop (realtime)

ndob:
  ros__parameters:
    L: [0.0, -1.0, 100.0, 10.0]  # eq. (46); -L has eigenvalues -5 +- 8.66i
    nominal.l1_m: 0.6
    nominal.l2_m: 0.6
    nominal.m1_kg: 2.0
    nominal.m2_kg: 2.0
    nominal.J1_kgm2: 0.06
    nominal.J2_kgm2: 0.06
    nominal.payload_kg: 30.0
    nominal.friction_Nms_per_rad: [0.0, 0.0]
    nominal.gravity_mps2: 0.0
    gap_timeout_s: 0.05
    max_estimate_Nm: 100000.0

ttc:
  ros__parameters:
    p1: [10.0, 0.0, 0.0, 10.0]   # p1 = p2 = 10 I
    p2: [10.0, 0.0, 0.0, 10.0]
    nominal.l1_m: 0.6
    nominal.l2_m: 0.6
    nominal.m1_kg: 2.0
    nominal.m2_kg: 2.0
    nominal.J1_kgm2: 0.06
    nominal.J2_kgm2: 0.06
    nominal.payload_kg: 30.0
    nominal.friction_Nms_per_rad: [0.0, 0.0]
    nominal.gravity_mps2: 0.0
    use_observer: true
    master_acceleration_source: topic
    accel_filter_hz: 50.0
    torque_limit_Nm: [1000.0, 1000.0]
    state_timeout_s: 0.1
    max_state_norm: 10000.0

# ---- named scenarios --------------------------------------------------------------------

# Remark 2: a constant disturbance is estimated and rejected exactly.
/scenario/constant_disturbance/slave_sim:
  ros__parameters:
    disturbance.kind: constant
    disturbance.offset: [10.0, 50.0]

# The master held still: the slave must hold the setpoint against a constant load.
/scenario/hold_setpoint/human_force:
  ros__parameters:
    force.kind: constant
    force.offset: [0.0, 0.0]
/scenario/hold_setpoint/slave_sim:
  ros__parameters:
    disturbance.kind: constant
    disturbance.offset: [10.0, 50.0]
/scenario/hold_setpoint/all:
  ros__parameters:
    duration_s: 10.0
    t_from_s: 5.0

# A load picked up at t = 5 s over 0.5 s.
/scenario/step_disturbance/slave_sim:
  ros__parameters:
    disturbance.kind: step
    disturbance.offset: [0.0, 0.0]
    disturbance.final: [10.0, 50.0]
    disturbance.step_time_s: 5.0
    disturbance.rise_time_s: 0.5

# Seeded band-limited noise around the paper's mean disturbance.
/scenario/noise_disturbance/slave_sim:
  ros__parameters:
    disturbance.kind: noise
    disturbance.offset: [10.0, 50.0]
    disturbance.noise_sigma: [5.0, 5.0]
    disturbance.noise_cutoff_hz: 1.0
    disturbance.seed: 7

# The operator sweeps frequency: 0.05 Hz to 0.5 Hz over the run.
/scenario/chirp_force/human_force:
  ros__parameters:
    force.kind: chirp
    force.amplitude: [1.0, 2.0]
    force.chirp_f0_hz: 0.05
    force.chirp_f1_hz: 0.5
    force.chirp_duration_s: 60.0

# Model mismatch: observer and controller believe the payload is 25 kg; it is 30 kg.
/scenario/model_mismatch/ndob:
  ros__parameters:
    nominal.payload_kg: 25.0
/scenario/model_mismatch/ttc:
  ros__parameters:
    nominal.payload_kg: 25.0

# A short paper run, for smoke tests and quick looks.
/scenario/paper_short/all:
  ros__parameters:
    duration_s: 12.0
    t_from_s: 2.0
