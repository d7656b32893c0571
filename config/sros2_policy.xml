<?xml version="1.0" encoding="UTF-8"?>
<!-- SROS2 access-control policy for the rig (schema: ROS 2 Access Control Policies, 0.2.0).
     Least privilege: each enclave may publish only the topics its node produces; only the
     ttc enclave may write the slave's torque command. Generate the DDS artifacts with
       ros2 security generate_artifacts -k $ROS_SECURITY_KEYSTORE -p config/sros2_policy.xml
     and start each node with  -\-ros-args -\-enclave /teleop/<node>  (teleop-ndob run does
     this itself when ROS_SECURITY_ENABLE=true, and uses /teleop/run for its own context).
     The PyPI Fast DDS has no security plugins: see docs/security.md.
     Topic names are relative to the profile's namespace (ns="/" here; change it if you
     push the rig into a namespace). -->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/teleop/human_force">
      <profiles>
        <profile ns="/" node="human_force">
          <topics publish="ALLOW"><topic>human/force</topic><topic>human/felt_torque</topic>
            <topic>diagnostics</topic><topic>rosout</topic><topic>parameter_events</topic>
          </topics>
          <!-- master/joint_states: the operator impedance of a bilateral run -->
          <topics subscribe="ALLOW"><topic>clock</topic><topic>rig/start_time</topic>
            <topic>master/joint_states</topic></topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/teleop/master_sim">
      <profiles>
        <profile ns="/" node="master_sim">
          <topics publish="ALLOW"><topic>master/joint_states</topic>
            <topic>master/joint_accelerations</topic><topic>master/feedback_torque</topic>
            <topic>master/feedback/energy</topic><topic>master/feedback/damping</topic>
            <topic>master/feedback/dissipated</topic><topic>diagnostics</topic>
            <topic>rosout</topic><topic>parameter_events</topic></topics>
          <!-- ndob/feedback_estimate, human/felt_torque: force feedback (docs/bilateral.md) -->
          <topics subscribe="ALLOW"><topic>human/force</topic><topic>clock</topic>
            <topic>rig/start_time</topic><topic>slave/joint_states</topic>
            <topic>ndob/feedback_estimate</topic><topic>human/felt_torque</topic></topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/teleop/slave_sim">
      <profiles>
        <profile ns="/" node="slave_sim">
          <topics publish="ALLOW"><topic>slave/joint_states</topic>
            <topic>slave/disturbance</topic><topic>diagnostics</topic>
            <topic>rosout</topic><topic>parameter_events</topic></topics>
          <topics subscribe="ALLOW"><topic>slave/effort_controller/commands</topic>
            <topic>clock</topic><topic>rig/start_time</topic></topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/teleop/ndob">
      <profiles>
        <profile ns="/" node="ndob">
          <topics publish="ALLOW"><topic>ndob/disturbance_estimate</topic>
            <topic>ndob/feedback_estimate</topic><topic>ndob/estimates/ndob</topic>
            <topic>ndob/estimates/momentum</topic>
            <topic>diagnostics</topic><topic>rosout</topic><topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW"><topic>slave/joint_states</topic><topic>clock</topic>
            <topic>rig/start_time</topic></topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/teleop/ttc">
      <profiles>
        <profile ns="/" node="ttc">
          <topics publish="ALLOW"><topic>slave/effort_controller/commands</topic>
            <topic>diagnostics</topic><topic>rosout</topic><topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW"><topic>master/joint_states</topic>
            <topic>master/joint_accelerations</topic><topic>slave/joint_states</topic>
            <topic>ndob/disturbance_estimate</topic><topic>clock</topic>
            <topic>rig/start_time</topic><topic>link/master/joint_states</topic>
            <topic>link/master/joint_accelerations</topic><topic>link/delivered</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/teleop/link">
      <profiles>
        <!-- the network link (docs/network.md): master side in, slave side out -->
        <profile ns="/" node="link">
          <topics publish="ALLOW"><topic>link/master/joint_states</topic>
            <topic>link/master/joint_accelerations</topic><topic>link/delivered</topic>
            <topic>diagnostics</topic><topic>rosout</topic><topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW"><topic>master/joint_states</topic>
            <topic>master/joint_accelerations</topic><topic>clock</topic>
            <topic>rig/start_time</topic></topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/teleop/run">
      <profiles>
        <!-- teleop-ndob run: the lockstep coordinator owns /clock (realtime: the latched
             rig/start_time) and watches every topic
             (it counts messages to name a node that does not answer); the recorder lives in
             the same process; a replayed master publishes in place of master_sim. -->
        <profile ns="/" node="coordinator">
          <topics publish="ALLOW"><topic>clock</topic><topic>rig/start_time</topic>
            <topic>rosout</topic><topic>parameter_events</topic></topics>
          <topics subscribe="ALLOW"><topic>human/force</topic><topic>master/joint_states</topic>
            <topic>master/joint_accelerations</topic><topic>slave/joint_states</topic>
            <topic>ndob/disturbance_estimate</topic>
            <topic>slave/effort_controller/commands</topic><topic>diagnostics</topic></topics>
        </profile>
        <profile ns="/" node="recorder">
          <topics publish="ALLOW"><topic>rosout</topic><topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW"><topic>*</topic></topics>
        </profile>
        <profile ns="/" node="master_replay">
          <topics publish="ALLOW"><topic>master/joint_states</topic>
            <topic>master/joint_accelerations</topic><topic>rosout</topic>
            <topic>parameter_events</topic></topics>
          <topics subscribe="ALLOW"><topic>clock</topic></topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/teleop/recorder">
      <profiles>
        <profile ns="/" node="recorder">
          <topics publish="ALLOW"><topic>rosout</topic><topic>parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW"><topic>*</topic></topics>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
