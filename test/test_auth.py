"""No stranger at the controls (issue 16.2, 16.6): the rig's messages carry a tag under the
run key; slave_sim, the ttc and the lockstep coordinator act only on tagged ones."""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _ros_helpers import Player, Recorder, make_node, rig_for, spinner, wait_matched
from conftest import wait_for
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from teleop_ndob_ros import topics
from teleop_ndob_ros.bag.codec import decode_columns
from teleop_ndob_ros.config import write_params_file
from teleop_ndob_ros.nodes import auth
from teleop_ndob_ros.nodes.convert import (
    BadInputError,
    Float64ArrayWriter,
    JointStateWriter,
    parse_float64_multiarray,
    parse_joint_state,
)

CMD = topics.SLAVE_COMMAND.name
J = ['joint1', 'joint2']


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    return auth.new_key_file(tmp_path)


@pytest.fixture
def signer(key_file: Path) -> auth.Signer:
    return auth.Signer(auth.read_key_file(key_file))


def _tagged_state(signer: auth.Signer, topic: str, stamp: int, pos: Any) -> bytes:
    w = JointStateWriter(JointState, J)
    w.write(stamp, np.asarray(pos, float), np.zeros(2), np.ones(2))
    w.set_frame_id(signer.frame_id(topic, stamp, J, *w.arrays()))
    return bytes(serialize_message(w.msg))


def _tagged_command(signer: auth.Signer | None, stamp: int, values: Any) -> Float64MultiArray:
    w = Float64ArrayWriter(Float64MultiArray, 2, MultiArrayDimension)
    w.write(np.asarray(values, float))
    if signer is not None:
        w.set_label(signer.label(CMD, stamp, w.values))
    return w.msg


# -- tags, no ROS graph ----------------------------------------------------------------------
def test_key_file_is_private_and_a_readable_one_is_refused(key_file: Path) -> None:
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    assert len(auth.read_key_file(key_file)) == auth.KEY_BYTES
    os.chmod(key_file, 0o644)
    with pytest.raises(auth.AuthError, match='lets others read the key; expected 600'):
        auth.read_key_file(key_file)
    with pytest.raises(auth.AuthError, match='cannot read the key file'):
        auth.read_key_file(key_file.parent / 'nope.key')


def test_a_tagged_joint_state_passes_and_any_change_is_refused(signer: auth.Signer,
                                                               tmp_path: Path) -> None:
    topic = topics.MASTER_STATE.name
    data = _tagged_state(signer, topic, 1_000_000, [0.1, 0.2])
    v = auth.Verifier(signer, topic)
    assert v.check_joint_state(parse_joint_state(data))
    # the same bytes under another key, on another topic, or with one float changed
    (tmp_path / 'other').mkdir()
    other = auth.Signer(auth.read_key_file(auth.new_key_file(tmp_path / 'other')))
    forged = _tagged_state(other, topic, 1_000_000, [0.1, 0.2])
    tampered = bytearray(data)
    tampered[-1] ^= 0x01  # the last byte of effort[1]
    for bad, where in ((forged, topic), (data, topics.DISTURBANCE_ESTIMATE.name),
                       (bytes(tampered), topic)):
        with pytest.raises(BadInputError, match='wrong tag') as exc:
            auth.Verifier(signer, where).check_joint_state(parse_joint_state(bad))
        assert exc.value.reason == 'unauthenticated'
    plain = JointState(name=J, position=[0.1, 0.2])
    with pytest.raises(BadInputError, match='untagged') as exc:
        v.check_joint_state(parse_joint_state(serialize_message(plain)))
    assert exc.value.reason == 'unauthenticated'
    # without the requirement an untagged message passes, a wrongly tagged one still not
    lax = auth.Verifier(signer, topic, required=False)
    assert not lax.check_joint_state(parse_joint_state(serialize_message(plain)))
    with pytest.raises(BadInputError, match='wrong tag'):
        lax.check_joint_state(parse_joint_state(forged))


def test_a_tagged_command_carries_its_stamp_and_a_replay_is_refused(signer: auth.Signer
                                                                    ) -> None:
    v = auth.Verifier(signer, CMD)
    first = serialize_message(_tagged_command(signer, 5_000_000, [1.0, -2.0]))
    labels, data = parse_float64_multiarray(first)
    assert v.check_array(labels, data) == 5_000_000
    v.accept(5_000_000)
    with pytest.raises(BadInputError, match='a replay') as exc:
        v.check_array(*parse_float64_multiarray(first))
    assert exc.value.reason == 'replayed'
    labels, data = parse_float64_multiarray(first)
    with pytest.raises(BadInputError, match='wrong tag'):  # the torque changed
        v.check_array(labels, np.array([777.0, -777.0]))
    with pytest.raises(BadInputError, match='wrong tag'):  # the stamp changed
        v.check_array([labels[0].replace('5000000', '6000000')], data)
    assert v.check_array(*parse_float64_multiarray(
        serialize_message(_tagged_command(signer, 6_000_000, [1.0, -2.0])))) == 6_000_000
    assert auth.Verifier(None, CMD).check_array([], data) is None  # no key: no check


def test_a_message_the_process_tagged_is_known_and_nothing_else_is(signer: auth.Signer,
                                                                   key_file: Path) -> None:
    # The bytes a publisher tagged are accepted without a second MAC by every receiver of the
    # key in the process; a changed byte, another topic or another key still face the MAC.
    topic = topics.SLAVE_STATE.name
    w = JointStateWriter(JointState, J)
    w.write(1_000_000, np.array([0.1, 0.2]), np.zeros(2), np.ones(2))
    w.set_frame_id(signer.frame_id(topic, 1_000_000, J, *w.arrays()))
    data = w.serialized()
    signer.remember(topic, data)  # what NodeAuth.tag_joint_state does before the publish
    same_key = auth.Signer(auth.read_key_file(key_file))  # another node's, same run key
    assert same_key.known(topic, data) and same_key.known(topic, data + bytes(4))
    assert not same_key.known(topics.DISTURBANCE_ESTIMATE.name, data)
    v = auth.Verifier(same_key, topic)
    assert v.check_joint_state(parse_joint_state(data), data)
    tampered = bytearray(data)
    tampered[-1] ^= 0x01
    assert not same_key.known(topic, bytes(tampered))
    with pytest.raises(BadInputError, match='wrong tag'):
        v.check_joint_state(parse_joint_state(bytes(tampered)), bytes(tampered))
    v.accept(1_000_000)
    with pytest.raises(BadInputError, match='a replay'):  # known bytes, an old stamp
        v.check_joint_state(parse_joint_state(data), data)
    other_dir = key_file.parent / 'other-key'
    other_dir.mkdir()
    other = auth.Signer(auth.read_key_file(auth.new_key_file(other_dir)))
    assert not other.known(topic, data)
    with pytest.raises(BadInputError, match='wrong tag'):
        auth.Verifier(other, topic).check_joint_state(parse_joint_state(data), data)


def test_the_bag_decoder_reads_tagged_messages_in_columns(signer: auth.Signer) -> None:
    def columns(msgs: list[bytes], kind: str) -> Any:
        buf = np.frombuffer(b''.join(msgs), dtype=np.uint8)
        lens = np.array([len(m) for m in msgs], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
        return decode_columns([(buf, starts, lens)], kind=kind, topic='t')

    stamps = [1_000_000 * k for k in range(1, 6)]
    cmds = [bytes(serialize_message(_tagged_command(signer, s, [s * 1e-6, -1.0])))
            for s in stamps]
    cmds.append(bytes(serialize_message(Float64MultiArray(data=[9.0, 9.0]))))  # untagged
    cols = columns(cmds, 'float64_array')
    np.testing.assert_array_equal(cols.arrays[0][:, 0], [1, 2, 3, 4, 5, 9])
    states = [_tagged_state(signer, 'x', s, [s * 1e-6, 0.0]) for s in stamps]
    cols = columns(states, 'joint_state')
    np.testing.assert_array_equal(cols.arrays[0][:, 0], [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(cols.stamp_ns, stamps)
    assert cols.strings[1:] == tuple(J)


# -- nodes -----------------------------------------------------------------------------------
def _params(rig: Any, tmp_path: Path, key_file: Path | None, **kw: Any) -> None:
    f = tmp_path / 'p.yaml'
    write_params_file(rig, f)
    auth.add_to_params_file(f, key_file=key_file, **kw)


def _slave_bench(ros_context: Any, executor: Any, tmp_path: Path, key_file: Path,
                 **kw: Any) -> tuple[Any, Player, Recorder]:
    from teleop_ndob_ros.nodes.slave_sim import SlaveSimNode

    rig = rig_for('paper', common={'duration_s': 1.0})
    _params(rig, tmp_path, key_file, **kw)
    node = make_node(SlaveSimNode, ros_context, rig, tmp_path, executor)
    player = Player(ros_context, 'intruder')
    rec = Recorder(ros_context, ['/slave/joint_states'])
    for n in (player, rec):
        executor.add_node(n)
    player.pub(topics.SLAVE_COMMAND)
    player.pub(topics.CLOCK)
    wait_matched(executor, [node, player, rec])
    player.clock(node.start_ns)
    wait_for(lambda: len(rec.rec['/slave/joint_states']) == 1, 10.0, what='state 0',
             spin=spinner(executor))
    return node, player, rec


def test_slave_sim_applies_only_the_rigs_commands(ros_context, executor, tmp_path, key_file,
                                                  signer):
    node, player, rec = _slave_bench(ros_context, executor, tmp_path, key_file)
    x0 = node.arm.x.copy()
    pub = player.pub(topics.SLAVE_COMMAND)
    forged = _tagged_command(signer, node.start_ns, [1.0, 2.0])
    forged.data = [777.0, -777.0]  # a rig command with its torque replaced
    key = f'rejected.{CMD}.unauthenticated'
    # one at a time, each counted before the next
    for i, msg in enumerate([_tagged_command(None, 0, [777.0, -777.0]), forged], 1):
        pub.publish(msg)
        wait_for(lambda i=i: node.rejected.get(key) == i, 10.0, what=key,
                 spin=spinner(executor))
    assert np.array_equal(node.arm.x, x0) and node.k == 0 and node.commands_applied == 0
    # the outsider is named: node, namespace and GID
    outsiders = node.diagnostic_values()[f'outsiders.{CMD}']
    assert outsiders.startswith('/intruder (gid ') and node.diagnostic_values()['auth'] == 'on'
    pub.publish(_tagged_command(signer, node.start_ns, [3.0, -4.0]))
    wait_for(lambda: len(rec.rec['/slave/joint_states']) == 2, 10.0, what='state 1',
             spin=spinner(executor))
    assert np.array_equal(rec.series('/slave/joint_states', 2)[1], [3.0, -4.0])
    pub.publish(_tagged_command(signer, node.start_ns, [3.0, -4.0]))  # recorded, replayed
    key = f'rejected.{CMD}.replayed'
    wait_for(lambda: node.rejected.get(key) == 1, 10.0, what=key, spin=spinner(executor))
    assert node.k == 1 and node.commands_applied == 1


def test_allow_external_commanders_applies_an_outsiders_command(ros_context, executor,
                                                                tmp_path, key_file):
    node, player, rec = _slave_bench(ros_context, executor, tmp_path, key_file,
                                     allow_external=True)
    assert node.diagnostic_values()['auth'] == 'open'
    player.pub(topics.SLAVE_COMMAND).publish(_tagged_command(None, 0, [777.0, -777.0]))
    wait_for(lambda: len(rec.rec['/slave/joint_states']) == 2, 10.0, what='state 1',
             spin=spinner(executor))
    assert np.array_equal(rec.series('/slave/joint_states', 2)[1], [777.0, -777.0])
    assert not node.rejected


def test_ttc_takes_no_master_slave_state_or_estimate_from_an_outsider(ros_context, executor,
                                                                tmp_path, key_file):
    from teleop_ndob_ros.nodes.ttc import TtcNode

    rig = rig_for('paper', common={'duration_s': 1.0})
    _params(rig, tmp_path, key_file)
    node = make_node(TtcNode, ros_context, rig, tmp_path, executor)
    player = Player(ros_context, 'intruder')
    executor.add_node(player)
    for t in (topics.MASTER_STATE, topics.MASTER_ACCEL, topics.DISTURBANCE_ESTIMATE,
              topics.SLAVE_STATE, topics.CLOCK):
        player.pub(t)
    wait_matched(executor, [node, player])
    player.clock(node.start_ns)
    s0 = node.start_ns
    player.joint_state(topics.MASTER_STATE, s0, node.common.master_joints, [0.1, 0.2],
                       [0.0, 0.0])
    player.array(topics.MASTER_ACCEL, [0.0, 0.0])
    player.joint_state(topics.DISTURBANCE_ESTIMATE, s0, J, effort=[5.0, 5.0])
    player.joint_state(topics.SLAVE_STATE, s0, J, [0.1, 0.2], [0.0, 0.0], [0.0, 0.0])
    want = {f'rejected.{t.name}.unauthenticated': 1
            for t in (topics.MASTER_STATE, topics.MASTER_ACCEL, topics.DISTURBANCE_ESTIMATE,
                      topics.SLAVE_STATE)}
    wait_for(lambda: node.rejected == want, 10.0, what=str(want), spin=spinner(executor))
    assert node.master is None and node.estimate is None and node._acc_latest is None
    assert node.slave is None
    # an outsider's message is not the rig's k-th: the count pairing is untouched
    assert node._master_received == 0 and node._acc_received == 0


def test_a_node_without_a_key_says_so_and_accepts_anyone(ros_context, executor, tmp_path):
    from teleop_ndob_ros.nodes.slave_sim import SlaveSimNode

    rig = rig_for('paper', common={'duration_s': 1.0})
    node = make_node(SlaveSimNode, ros_context, rig, tmp_path, executor)
    assert node.auth.mode == 'off' and node.diagnostic_values()['auth'] == 'off'


def test_a_bad_key_file_is_a_parameter_error(ros_context, executor, tmp_path, key_file):
    from teleop_ndob_ros.nodes.slave_sim import SlaveSimNode

    rig = rig_for('paper', common={'duration_s': 1.0})
    os.chmod(key_file, 0o644)
    _params(rig, tmp_path, key_file)
    with pytest.raises(auth.AuthError, match='expected 600'):
        make_node(SlaveSimNode, ros_context, rig, tmp_path, executor)


# -- the graph -------------------------------------------------------------------------------
#: the rig's nodes each outsider topic is aimed at (the recorder matching first is not enough)
_OUTSIDER_TARGETS = {topics.SLAVE_COMMAND.name: {'slave_sim'},
                     topics.MASTER_STATE.name: {'ttc'},
                     topics.DISTURBANCE_ESTIMATE.name: {'ttc'},
                     topics.SLAVE_STATE.name: {'ttc', 'ndob'}}


class _Outsider:
    """An outsider on the run's domain (like issue 16's probe attacker.py): every poll it
    sends a NaN command, a valid torque [777, -777], and a master state and an estimate
    stamped with the current step, all untagged."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = Player(self.ctx, 'intruder')
        for t in (topics.SLAVE_COMMAND, topics.MASTER_STATE, topics.DISTURBANCE_ESTIMATE,
                  topics.SLAVE_STATE):
            self.node.pub(t)
        self.sent = 0

    def _matched(self) -> bool:
        for name, want in _OUTSIDER_TARGETS.items():
            got = {i.node_name for i in self.node.get_subscriptions_info_by_topic(name)}
            if not want <= got:
                return False
        return True

    def poll(self, coord: Any) -> None:
        if not self.sent:
            # Lockstep waits for this poll: the run's length in steps does not depend on
            # when discovery matches the outsider to its targets on this machine.
            wait_for(self._matched, 60.0, what="the outsider matched to the rig's nodes")
        stamp = coord.start_ns + max(coord.k, 0) * coord.period_ns
        self.node.array(topics.SLAVE_COMMAND, [float('nan'), 1.0])
        self.node.array(topics.SLAVE_COMMAND, [777.0, -777.0])
        self.node.joint_state(topics.MASTER_STATE, stamp, J, [0.0, 0.0], [0.0, 0.0])
        self.node.joint_state(topics.DISTURBANCE_ESTIMATE, stamp, J, effort=[50.0, 50.0])
        # a slave state one step ahead, as slave_sim would publish it next
        self.node.joint_state(topics.SLAVE_STATE, stamp + coord.period_ns, J, [1.0, 1.0],
                              [0.0, 0.0], [0.0, 0.0])
        self.sent += 1

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _final_diagnostics(bag: Path) -> dict[str, dict[str, str]]:
    from teleop_ndob_ros.bag import BagReader

    out: dict[str, dict[str, str]] = {}
    with BagReader(bag) as r:
        for m in r.messages([topics.DIAGNOSTICS.name]):
            for st in r.deserialize(m).status:
                out[st.name] = {kv.key: kv.value for kv in st.values}
    return out


@pytest.mark.ros
def test_outsiders_neither_steer_nor_clock_a_lockstep_run(tmp_path: Path) -> None:
    from teleop_ndob_ros.bag import BagReader
    from teleop_ndob_ros.core.simulation import simulate_discrete
    from teleop_ndob_ros.domains import leased_domain
    from teleop_ndob_ros.graph.runner import run_graph
    from teleop_ndob_ros.scenario import loop_setup

    rig = rig_for('paper', common={'duration_s': 1.0, 'timing': 'lockstep'})
    bag = tmp_path / 'bag'
    outsider: list[_Outsider] = []
    rejected: dict[str, int] = {}

    def on_poll(coord: Any) -> None:
        outsider[0].poll(coord)
        rejected.update(coord.rejected)

    with leased_domain() as did:
        outsider.append(_Outsider(did))
        try:
            # a generous step timeout: the machine is shared, and a stall is not the point
            # The outsider's share of the inputs depends on how fast the run steps (one burst
            # per poll); the verdict's reject share is judged elsewhere, so it is lifted here.
            from teleop_ndob_ros.graph.verdict import Thresholds

            res = run_graph(rig, domain_id=did, record_dir=bag, quiet=True, on_poll=on_poll,
                            step_timeout_s=60.0, thresholds=Thresholds(max_reject_share=1.0))
        finally:
            outsider[0].close()
    assert res.ok, res.error
    assert outsider[0].sent > 0 and rejected.get('unauthenticated', 0) > 0
    offline = simulate_discrete(loop_setup(rig))
    assert res.steps == len(offline.t)  # the outsider's commands advanced nothing
    with BagReader(bag) as r:  # the bag holds the outsider's messages too: nothing hidden
        states = [parse_joint_state(m.data) for m in r.messages([topics.SLAVE_STATE.name])]
    rig_states = [m for m in states if m.frame_id.startswith(auth.TAG_PREFIX)]
    assert len(states) > len(rig_states)
    # every sample of the slave is the offline run's: no outsider torque was applied
    position = np.array([m.position for m in rig_states])
    effort = np.array([m.effort for m in rig_states])
    assert position.shape == offline.q.shape
    np.testing.assert_allclose(position, offline.q, rtol=0, atol=1e-9)
    assert not np.any(np.abs(effort) == 777.0)
    diag = _final_diagnostics(bag)
    assert int(diag['slave_sim'][f'rejected.{CMD}.unauthenticated']) > 0
    assert '/intruder' in diag['slave_sim'][f'outsiders.{CMD}']
    for t in (topics.MASTER_STATE, topics.DISTURBANCE_ESTIMATE, topics.SLAVE_STATE):
        assert int(diag['ttc'][f'rejected.{t.name}.unauthenticated']) > 0
        assert '/intruder' in diag['ttc'][f'outsiders.{t.name}']
    assert int(diag['ndob'][f'rejected.{topics.SLAVE_STATE.name}.unauthenticated']) > 0


def _realtime_run_with_outsider(tmp_path: Path, **kw: Any) -> tuple[Any, np.ndarray, int]:
    """A 3 s realtime run at 100 Hz with an outsider commanding [777, -777] every poll;
    -> (result, the recorded slave efforts, commands the outsider sent)."""
    from teleop_ndob_ros.bag import BagReader
    from teleop_ndob_ros.domains import leased_domain
    from teleop_ndob_ros.graph.runner import run_graph

    rig = rig_for('paper', common={'duration_s': 3.0, 'timing': 'realtime', 'rate_hz': 100.0})
    bag = tmp_path / 'rt'
    sent = [0]
    with leased_domain() as did:
        import rclpy
        from rclpy.context import Context

        ctx = Context()
        rclpy.init(context=ctx, domain_id=did)
        intruder = Player(ctx, 'intruder')
        pub = intruder.pub(topics.SLAVE_COMMAND)

        def on_poll(_coord: Any) -> None:
            if pub.get_subscription_count() > 0:
                intruder.array(topics.SLAVE_COMMAND, [777.0, -777.0])
                sent[0] += 1

        try:
            res = run_graph(rig, domain_id=did, record_dir=bag, quiet=True, on_poll=on_poll,
                            **kw)
        finally:
            intruder.destroy_node()
            rclpy.try_shutdown(context=ctx)
    with BagReader(bag) as r:
        effort = r.joint_states(topics.SLAVE_STATE.name).effort
    return res, effort, sent[0]


@pytest.mark.ros
def test_realtime_an_outsiders_torque_is_never_applied(tmp_path: Path) -> None:
    res, effort, sent = _realtime_run_with_outsider(tmp_path)
    # The run is judged, loudly: the outsider's share of the commands is what it rejected.
    assert res.verdict is not None and res.verdict.status != 'ok', res.error
    found = [f for f in res.verdict.findings if f.cause == 'rejections']
    assert any(f.node == 'slave_sim' and 'unauthenticated' in f.message for f in found), \
        res.verdict.findings
    # How many it sent depends on when discovery matched it on this machine: one is enough,
    # and the slave's own count below shows its commands arrived and were refused.
    assert sent > 0 and len(effort) > 0, (sent, len(effort))
    assert not np.any(np.all(effort == [777.0, -777.0], axis=1))
    diag = _final_diagnostics(tmp_path / 'rt')
    assert int(diag['slave_sim'][f'rejected.{CMD}.unauthenticated']) > 0


@pytest.mark.ros
def test_realtime_allow_external_commanders_applies_the_outsiders_torque(tmp_path: Path
                                                                         ) -> None:
    _, effort, sent = _realtime_run_with_outsider(tmp_path, allow_external_commanders=True)
    assert sent > 10, sent
    # the slave applies the newest command at each tick: some of them are the outsider's
    assert np.any(np.all(effort == [777.0, -777.0], axis=1))
