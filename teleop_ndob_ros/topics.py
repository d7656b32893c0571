"""Every topic of the graph, defined once.

Names are relative so that a namespace (``--ros-args -r __ns:=/rig1``) moves the whole rig.
The slave side follows ros2_control: ``joint_state_broadcaster`` publishes
``slave/joint_states`` and a ``JointGroupEffortController`` named ``effort_controller`` in
namespace ``slave`` consumes ``slave/effort_controller/commands``, so a real driver drops in.

This module is plain data and imports no rclpy; :mod:`teleop_ndob_ros.nodes.qos` turns the
QoS fields into ``rclpy.qos.QoSProfile`` objects.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Topic:
    """A topic of the graph.

    :param name: relative topic name.
    :param type_name: ROS 2 type, ``pkg/msg/Type``.
    :param content: what the message holds, with units.
    :param reliable: RELIABLE (True) or BEST_EFFORT.
    :param pub_depth: publisher KEEP_LAST depth; deep enough that a recorder never loses a
        sample at the graph's rate, and costs no latency (it is the retransmit buffer).
    :param sub_depth: depth of control subscriptions; 1 keeps latency bounded under overload
        because a controller only ever wants the newest sample.
    """

    name: str
    type_name: str
    content: str
    reliable: bool = True
    pub_depth: int = 100
    sub_depth: int = 1
    latched: bool = False  # TRANSIENT_LOCAL: a late joiner gets the last sample


JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64_ARRAY = 'std_msgs/msg/Float64MultiArray'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'
LOG_TYPE = 'rcl_interfaces/msg/Log'

HUMAN_FORCE = Topic('human/force', FLOAT64_ARRAY, '[Fx, Fy] human force at the master tip, N')
MASTER_STATE = Topic(
    'master/joint_states', JOINT_STATE,
    'master q (rad), qdot (rad/s), effort = applied J^T F_H (N m); stamp = sample time')
MASTER_ACCEL = Topic(
    'master/joint_accelerations', FLOAT64_ARRAY,
    'master qddot (rad/s^2) in joint order, published just before master/joint_states')
SLAVE_STATE = Topic(
    'slave/joint_states', JOINT_STATE,
    'slave q (rad), qdot (rad/s), effort = torque applied over the last period (N m)')
SLAVE_COMMAND = Topic(
    'slave/effort_controller/commands', FLOAT64_ARRAY,
    'tau (N m) in the order of the joints parameter (JointGroupEffortController)')
DISTURBANCE_ESTIMATE = Topic(
    'ndob/disturbance_estimate', JOINT_STATE,
    'd_hat (N m) in effort; stamp = the slave sample it was computed from')
DISTURBANCE = Topic(
    'slave/disturbance', JOINT_STATE,
    'the injected d (N m) in effort, for evaluation only: NDOB and TTC never subscribe')
CLOCK = Topic('/clock', CLOCK_TYPE, 'sim time, advanced one step at a time in lockstep',
              pub_depth=10, sub_depth=10)
RIG_START = Topic(
    'rig/start_time', 'builtin_interfaces/msg/Time',
    'realtime: ROS time (system clock) of scenario t = 0 of the profiles; latched, published '
    'once by the runner; an external driver needs it not', pub_depth=1, sub_depth=1,
    latched=True)
DIAGNOSTICS = Topic(
    'diagnostics', DIAGNOSTICS_TYPE,
    'per-node timing (period jitter, missed deadlines, input age) and rejected-input counts',
    pub_depth=100, sub_depth=10)

#: Every node's log (rclpy publishes it; the run records it and relays warnings to stderr).
#: rcl offers it RELIABLE, TRANSIENT_LOCAL, depth 1000.
ROSOUT = Topic('/rosout', LOG_TYPE, "every node's log messages (rcl_interfaces/msg/Log)",
               pub_depth=1000, sub_depth=100)

#: Every topic of the graph, in data-flow order (the order in which a lockstep step visits them).
GRAPH_TOPICS: tuple[Topic, ...] = (
    CLOCK, HUMAN_FORCE, MASTER_ACCEL, MASTER_STATE, SLAVE_STATE, DISTURBANCE,
    DISTURBANCE_ESTIMATE, SLAVE_COMMAND, DIAGNOSTICS,
)

BY_NAME: dict[str, Topic] = {t.name: t for t in GRAPH_TOPICS}

PARAMETER_EVENTS = Topic(
    '/parameter_events', 'rcl_interfaces/msg/ParameterEvent',
    "every node's accepted parameter changes (rclpy publishes them): live gains L, p1, p2",
    pub_depth=1000, sub_depth=1000)
# The link node's slave-side names (nodes/link.py, docs/network.md): the master's samples as
# they arrived across the link, the master's stamps kept.
LINK_MASTER_STATE = Topic(
    'link/master/joint_states', JOINT_STATE,
    'master/joint_states as it arrived on the slave side across the link; stamp = the '
    "master's sample time")
LINK_MASTER_ACCEL = Topic(
    'link/master/joint_accelerations', FLOAT64_ARRAY,
    'master/joint_accelerations across the link, published just before its joint state')
LINK_DELIVERED = Topic(
    'link/delivered', FLOAT64_ARRAY,
    "lockstep: [samples delivered so far], one per step, after that step's deliveries")
LINK_TOPICS: tuple[Topic, ...] = (LINK_MASTER_ACCEL, LINK_MASTER_STATE, LINK_DELIVERED)

# Bilateral (docs/bilateral.md): the operator's reaction and the feedback channel's energy,
# one message per sample, tagged with the master's sample stamp, per master joint.
HUMAN_FELT = Topic(
    'human/felt_torque', FLOAT64_ARRAY,
    "bilateral: tau_felt = -tau_h, the operator impedance's reaction (N m); the master "
    'applies tau_h over the next period')
FEEDBACK_TORQUE = Topic(
    'master/feedback_torque', FLOAT64_ARRAY,
    'bilateral: tau_fb = K_f d_hat as applied on the master after TDPA (N m)')
TDPA_ENERGY = Topic(
    'master/feedback/energy', FLOAT64_ARRAY,
    "bilateral: the passivity observer's energy W per port (J); zeros with tdpa off")
TDPA_DAMPING = Topic(
    'master/feedback/damping', FLOAT64_ARRAY,
    'bilateral: the damping alpha the passivity controller added (N m s/rad)')
TDPA_DISSIPATED = Topic(
    'master/feedback/dissipated', FLOAT64_ARRAY,
    'bilateral: the energy the passivity controller dissipated so far (J)')
BILATERAL_TOPICS: tuple[Topic, ...] = (HUMAN_FELT, FEEDBACK_TORQUE, TDPA_ENERGY,
                                       TDPA_DAMPING, TDPA_DISSIPATED)

# The ndob node's estimates besides ndob/disturbance_estimate (the one the TTC cancels), see
# docs/bilateral.md: the one the master feels, on every sample whatever the node's
# observer setting, and with observer 'both' each observer's own.
FEEDBACK_ESTIMATE = Topic(
    'ndob/feedback_estimate', JOINT_STATE,
    'the d_hat (N m, effort) the master feels (ndob.feedback_estimate: ndob or momentum); '
    'stamp = the slave sample; published on every sample, beside ndob/disturbance_estimate')
ESTIMATE_NDOB = Topic(
    'ndob/estimates/ndob', JOINT_STATE,
    "observer 'both': the NDOB's d_hat (N m, effort); stamp = the slave sample")
ESTIMATE_MOMENTUM = Topic(
    'ndob/estimates/momentum', JOINT_STATE,
    "observer 'both': the momentum observer's r (N m, effort); stamp = the slave sample")
#: each observer's own estimate topic (:data:`~.core.momentum.OBSERVERS` but 'both')
OBSERVER_ESTIMATES: dict[str, Topic] = {'ndob': ESTIMATE_NDOB, 'momentum': ESTIMATE_MOMENTUM}
OBSERVER_TOPICS: tuple[Topic, ...] = (FEEDBACK_ESTIMATE, ESTIMATE_NDOB, ESTIMATE_MOMENTUM)

#: Topics the recorder records besides the graph's data: what changed during the run, the
#: link's slave-side topics and the bilateral ones (present only in such runs), and the
#: ndob's further estimates.
RECORDED_EXTRA: tuple[Topic, ...] = (PARAMETER_EVENTS, *LINK_TOPICS, *BILATERAL_TOPICS,
                                     *OBSERVER_TOPICS)
