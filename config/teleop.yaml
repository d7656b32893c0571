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
    rt_priority: 0               # realtime: SCHED_FIFO priority of the rig processes, e.g. 50 (0: normal scheduler)
    cpu_affinity: auto           # realtime: each side on a CPU of its own, the runner on the rest ('': the system's placement)
    lockstep_sched: normal       # lockstep: batch runs the rig on SCHED_BATCH: faster on an idle machine, much slower beside CPU-bound work

human_force:
  ros__parameters:
    force.kind: paper            # eq. (45): F_H = [0.2 cos(0.5 t), 2 sin(0.5 t)] N
    impedance: false             # bilateral: set from master_sim.feedback.enabled
    hand.stiffness_N_per_m: 300.0   # K_h, a relaxed grip (Tsuji et al. 1995)
    hand.damping_Ns_per_m: 10.0     # B_h (Tsuji et al. 1995; Gomi & Osu 1998)
    intended_path: model         # the master's own path under the force; circle: the hand's
    circle.radius_m: 0.09        # intended_path circle: radius (the ur5_payload loop)
    circle.period_s: 10.0        # intended_path circle: one turn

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
    gravity_compensation: true   # URDF masters only: the leader's motors cancel g(q)
    q0_rad: [0.0, 1.5707963267948966]
    qd0_rad_s: [0.0, 0.0]
    substeps: 1
    start_from_slave: false      # run --slave external sets it: start where the robot is
    home: false                  # run --home: move the slave home first
    home_q_rad: [0.0, 1.5707963267948966]
    home_speed_rad_s: 0.2
    feedback.enabled: false      # bilateral (docs/bilateral.md): the master feels K_f d_hat
    feedback.gain: 0.0           # K_f, live
    feedback.delay_steps: 0      # slave->master delay of d_hat (samples), loopback only
    feedback.over_link: true     # with link.enabled, d_hat returns over the link (seed + 1)
    feedback.tdpa: "off"         # off, one_port, two_port
    feedback.space: joint        # joint, or task (through the Jacobians)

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
    ee_wrench.kind: constant     # URDF arms: a wrench [F; T] at robot.ee_frame, through J^T
    ee_wrench.offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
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
    observer: ndob            # ndob | momentum | both (docs/bilateral.md)
    estimate_used: ''         # the one the TTC cancels; '': the NDOB when it runs
    feedback_estimate: ''     # the one the master feels; '': estimate_used
    momentum_gain: 10.0       # K_O, 1/s: the paper L's natural frequency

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
    # Joint limits the slave's state must keep (a URDF's by default; +-1e6 = none)
    position_lower_rad: [-1000000.0, -1000000.0]
    position_upper_rad: [1000000.0, 1000000.0]
    velocity_limit_rad_s: [1000000.0, 1000000.0]
    state_timeout_s: 0.1
    max_state_norm: 10000.0
    link.enabled: false          # set from link.enabled (docs/network.md)
    link.master_prediction: none # none | constant_velocity | constant_acceleration
    link.master_timeout_s: 0.1   # newest master sample older: hold (q_last, 0, 0)
    link.master_blend_s: 0.1     # a hold or a resume fades in over this long

# The network link master side -> slave side (docs/network.md); off by default.
link:
  ros__parameters:
    enabled: false
    seed: 0
    delay_ms: 0.0                # fixed one-way delay
    jitter: none                 # none | uniform [0, jitter_ms] | exponential (mean jitter_ms)
    jitter_ms: 0.0
    loss_model: bernoulli        # bernoulli (loss_pct) | gilbert_elliott (ge_*)
    loss_pct: 0.0
    ge_p_good_bad: 0.0
    ge_p_bad_good: 1.0
    ge_loss_good: 0.0
    ge_loss_bad: 1.0
    in_order: true               # false: jitter above a period reorders samples
    bandwidth_kbps: 0.0          # 0: no cap
    packet_bytes: 400
    netem: false                 # --hosts netns: also tc netem on the veth, if the kernel has it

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

# ---- URDF arms (Pinocchio; docs/robots.md) ------------------------------------------------

# The paper's run through the paper's arm as a URDF (config/urdf/paper_two_link.urdf): the
# same metrics as the analytic model (test_urdf_paper.py). Absolute link angles as (37)-(44);
# the joint axes are vertical, so gravity does no work, and it is switched off besides.
/scenario/paper_urdf/slave_sim:
  ros__parameters:
    robot.example: paper_two_link
    robot.angles: absolute
    robot.task_axes: xy
    robot.gravity_mps2: [0.0, 0.0, 0.0]
    robot.payload_kg: 30.0       # a point mass at frame `tip`, as (41)-(43)

# A UR5 carrying a 5 kg tool at tool0, in gravity, elbow up. A sinusoidal load on the shoulder
# and the elbow; the operator draws a loop of about 9 cm radius at the tool with a rotating
# horizontal force on a gravity-compensated, damped leader (see docs/robots.md for the choice).
/scenario/ur5_payload/all:
  ros__parameters:
    duration_s: 10.0             # one turn of the operator's hand
    t_from_s: 2.0
/scenario/ur5_payload/slave_sim:
  ros__parameters:
    robot.example: ur5
    robot.ee_frame: tool0
    robot.payload_kg: 5.0
    q0_rad: [0.0, -1.2, 1.5, -1.9, -1.5707963267948966, 0.0]
    disturbance.kind: sinusoid
    disturbance.offset: [0.0, 10.0, 5.0, 0.0, 0.0, 0.0]
    disturbance.amplitude: [0.0, 10.0, 5.0, 0.0, 0.0, 0.0]
    disturbance.omega_rad_s: [0.0, 0.5, 2.0, 0.0, 0.0, 0.0]
    disturbance.phase_rad: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
/scenario/ur5_payload/master_sim:
  ros__parameters:
    robot.friction_Nms_per_rad: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]  # the hand damps the leader
    q0_rad: [0.0, -1.2, 1.5, -1.9, -1.5707963267948966, 0.0]
# Gains: the UR5's wrist is light, so the paper's soft gains let a shoulder/elbow estimation
# error swing it by 0.2 rad; here the observer is five times faster than the paper's, without
# coupling (L = 50 I: real poles at -50, h 50 = 0.05 at 1 kHz), and the error system is
# critically damped at -10 (p1 = 20 I, p2 = 100 I).
/scenario/ur5_payload/ndob:
  ros__parameters:
    L: [50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0]
/scenario/ur5_payload/ttc:
  ros__parameters:
    p1: [20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0]
    p2: [100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0]
/scenario/ur5_payload/human_force:
  ros__parameters:
    force.kind: sinusoid           # F = [-2 sin(w t), 0.75 cos(w t), 0] N, one turn in 10 s
    force.offset: [0.0, 0.0, 0.0]
    force.amplitude: [2.0, 0.75, 0.0]
    force.omega_rad_s: [0.6283185307179586, 0.6283185307179586, 0.0]
    force.phase_rad: [3.141592653589793, 1.5707963267948966, 0.0]

# The double pendulum of example-robot-data (0.5 kg, joints about x), hanging in gravity: a
# constant load on the shoulder, a step on the elbow at 5 s; the operator swings the leader's
# tip sideways (y) by about +-5 cm.
/scenario/double_pendulum_gravity/all:
  ros__parameters:
    duration_s: 20.0
    t_from_s: 3.0
/scenario/double_pendulum_gravity/slave_sim:
  ros__parameters:
    robot.example: double_pendulum
    robot.ee_frame: link3
    robot.friction_Nms_per_rad: [0.0, 0.0]
    q0_rad: [2.841592653589793, 0.3]   # hanging, the upper arm 0.3 rad off the vertical
    torque_limit_Nm: [5.0, 5.0]
    disturbance.kind: step
    disturbance.offset: [0.05, 0.0]
    disturbance.final: [0.05, 0.03]
    disturbance.step_time_s: 5.0
    disturbance.rise_time_s: 0.5
/scenario/double_pendulum_gravity/master_sim:
  ros__parameters:
    robot.friction_Nms_per_rad: [0.05, 0.05]   # the URDF's joint damping
    q0_rad: [2.841592653589793, 0.3]   # hanging, the upper arm 0.3 rad off the vertical
# The arm is ~1000 times lighter than the paper's (mu = 3.3e-4 kg m^2), so an estimation
# error moves it ~1000 times more (21): the observer is ten times faster than the paper's
# (poles -50 +- 86.6i, its damping ratio) and the error system critically damped at -10.
/scenario/double_pendulum_gravity/ttc:
  ros__parameters:
    torque_limit_Nm: [5.0, 5.0]
    p1: [20.0, 0.0, 0.0, 20.0]
    p2: [100.0, 0.0, 0.0, 100.0]
/scenario/double_pendulum_gravity/ndob:
  ros__parameters:
    L: [50.0, 86.60254037844386, -86.60254037844386, 50.0]
/scenario/double_pendulum_gravity/human_force:
  ros__parameters:
    force.kind: sinusoid
    force.offset: [0.0, 0.0, 0.0]
    force.amplitude: [0.0, 0.02, 0.0]
    force.omega_rad_s: [0.0, 1.0, 0.0]
    force.phase_rad: [0.0, 0.0, 0.0]

# A Franka Panda pushing on a wall: its fingers locked half open, the hand's TCP as the
# end-effector, in gravity, from the "ready" pose. The operator leans on the leader's tool
# (+3 N along x, moving it about 10 cm forward); from 3 s a wall in front of the follower's tool pushes back with
# 30 N (an end-effector wrench step, rising over 0.2 s, through J^T): the observer estimates
# that contact as a joint disturbance and the TTC holds the tool on the master's path.
/scenario/panda_contact/all:
  ros__parameters:
    duration_s: 8.0
    t_from_s: 1.5
/scenario/panda_contact/slave_sim:
  ros__parameters:
    robot.example: panda
    robot.joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
    robot.locked_joints: [panda_finger_joint1, panda_finger_joint2]
    robot.locked_values: [0.02, 0.02]
    robot.ee_frame: panda_hand_tcp
    robot.friction_Nms_per_rad: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    q0_rad: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
    disturbance.kind: constant
    disturbance.offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    ee_wrench.kind: step           # the wall: -30 N along x from 3 s, a 0.2 s rise
    ee_wrench.offset: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    ee_wrench.final: [-30.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    ee_wrench.step_time_s: 3.0
    ee_wrench.rise_time_s: 0.2
/scenario/panda_contact/master_sim:
  ros__parameters:
    robot.friction_Nms_per_rad: [30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 10.0]  # the hand holds the leader firmly (a stiffer wrist damping is a stiff ODE for RK4 at 1 kHz)
    q0_rad: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
/scenario/panda_contact/human_force:
  ros__parameters:
    force.kind: step               # the operator leans on the tool: +3 N along x
    force.offset: [0.0, 0.0, 0.0]
    force.final: [3.0, 0.0, 0.0]
    force.step_time_s: 0.5
    force.rise_time_s: 0.5
# The observer five times faster than the paper's, uncoupled (L = 50 I), the error system
# critically damped at -10 (p1 = 20 I, p2 = 100 I), as ur5_payload: the wrist is light.
/scenario/panda_contact/ndob:
  ros__parameters:
    L: [50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0]
/scenario/panda_contact/ttc:
  ros__parameters:
    p1: [20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0]
    p2: [100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0]

# The low-cost SO-101 leader/follower pair (LeRobot): five joints, the gripper locked, in
# gravity. The leader is the same arm, gravity-compensated and damped by the hand; the
# operator moves its joints directly (the human force as joint torques, robot.task_axes:
# joint). The follower carries a 100 g object in its gripper and feels a slow load on the
# shoulder lift and elbow (a cable, a spring).
/scenario/so101_teleop/all:
  ros__parameters:
    duration_s: 10.0
    t_from_s: 2.0
/scenario/so101_teleop/slave_sim:
  ros__parameters:
    robot.example: so101
    robot.locked_joints: [gripper]
    robot.locked_values: [0.0]
    robot.ee_frame: gripper_frame_link
    robot.payload_kg: 0.1
    q0_rad: [0.0, 0.0, 0.0, 0.0, 0.0]
    disturbance.kind: sinusoid
    disturbance.offset: [0.0, 0.1, 0.05, 0.0, 0.0]
    disturbance.amplitude: [0.0, 0.05, 0.05, 0.0, 0.0]
    disturbance.omega_rad_s: [0.0, 1.0, 2.0, 0.0, 0.0]
    disturbance.phase_rad: [0.0, 0.0, 0.0, 0.0, 0.0]
/scenario/so101_teleop/master_sim:
  ros__parameters:
    robot.task_axes: joint
    robot.friction_Nms_per_rad: [0.05, 0.05, 0.05, 0.05, 0.05]  # the hand damps the leader
    q0_rad: [0.0, 0.0, 0.0, 0.0, 0.0]
/scenario/so101_teleop/human_force:
  ros__parameters:
    force.kind: sinusoid           # joint torques on the leader: pan, lift and elbow swing
    force.offset: [0.0, 0.0, 0.0, 0.0, 0.0]
    force.amplitude: [0.02, 0.02, 0.02, 0.005, 0.0]
    force.omega_rad_s: [0.5, 0.7, 0.9, 1.1, 0.0]
    force.phase_rad: [0.0, 0.0, 0.0, 0.0, 0.0]
# A 0.6 kg arm (mu ~ 1e-4 kg m^2): the observer ten times faster than the paper's, uncoupled
# (L = 50 I), the error system critically damped at -10.
/scenario/so101_teleop/ndob:
  ros__parameters:
    L: [50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0]
/scenario/so101_teleop/ttc:
  ros__parameters:
    p1: [20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0]
    p2: [100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0]
