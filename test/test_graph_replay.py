"""``teleop-ndob run --master replay:BAG`` with a bag the graph recorded: its master
messages carry the tags of the run that recorded them, under that run's key, and the bag
starts with the 3-D scene's latched topics a second before the first master sample. The
player re-tags each message under the new run's key and plays from the first master
sample, so the rig takes the recording as it takes ``master_sim``'s messages, in lockstep
and in realtime, and a stranger on the master topics is still refused."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teleop_ndob_ros import topics
from teleop_ndob_ros.bag import BagReader
from teleop_ndob_ros.bag.codec import parse_float64_multiarray, parse_joint_state
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.domains import leased_domain
from teleop_ndob_ros.graph.runner import run_graph
from teleop_ndob_ros.nodes import auth
from teleop_ndob_ros.nodes.convert import BadInputError
from teleop_ndob_ros.nodes.master_replay import Retagger, make_master_replay
from teleop_ndob_ros.nodes.replay import ReplayNode

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def graph_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lockstep graph run's bag (1 s): tagged under a key that is gone with its run."""
    rig = load_rig(None, 'paper', {'common': {'duration_s': 1.0, 't_from_s': 0.5}})
    bag = tmp_path_factory.mktemp('graph') / 'bag'
    with leased_domain() as did:
        res = run_graph(rig, domain_id=did, layout='single', record_dir=bag, quiet=True)
    assert res.ok, res.error
    return bag


def _master_messages(bag: Path) -> tuple[list[bytes], list[bytes]]:
    with BagReader(bag) as r:
        states = [m.data for m in r.messages([r.resolve_topic(topics.MASTER_STATE.name)])]
        accels = [m.data for m in r.messages([r.resolve_topic(topics.MASTER_ACCEL.name)])]
    return states, accels


def test_a_recorded_master_is_refused_under_a_new_key_and_taken_once_re_tagged(
        graph_bag: Path) -> None:
    signer = auth.Signer(os.urandom(auth.KEY_BYTES))
    states, accels = _master_messages(graph_bag)
    state, accel = parse_joint_state(states[5]), parse_float64_multiarray(accels[5])
    with pytest.raises(BadInputError, match='wrong tag'):
        auth.Verifier(signer, topics.MASTER_STATE.name).check_joint_state(state)
    with pytest.raises(BadInputError, match='wrong tag'):
        auth.Verifier(signer, topics.MASTER_ACCEL.name).check_array(*accel)
    retag = Retagger(signer)
    # a fresh Signer of the key: nothing remembered, every tag computed and compared
    other = auth.Signer(signer._key)
    vs = auth.Verifier(other, topics.MASTER_STATE.name)
    va = auth.Verifier(other, topics.MASTER_ACCEL.name)
    for k in range(5, 15):
        got = parse_joint_state(retag.state(states[k]))
        want = parse_joint_state(states[k])
        assert vs.check_joint_state(got)
        vs.accept(got.stamp_ns)
        assert got.name == want.name and got.stamp_ns == want.stamp_ns
        for f in ('position', 'velocity', 'effort'):
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f))
        labels, values = parse_float64_multiarray(retag.accel(accels[k], got.stamp_ns))
        assert va.check_array(labels, values) == got.stamp_ns
        va.accept(got.stamp_ns)
        np.testing.assert_array_equal(values, parse_float64_multiarray(accels[k])[1])


def test_the_realtime_player_starts_at_the_first_master_sample(graph_bag: Path,
                                                               ros_context: Any) -> None:
    with BagReader(graph_bag) as r:
        first = next(iter(r.messages([r.resolve_topic(topics.MASTER_STATE.name)]))).log_time_ns
        bag_start = r.start_ns
    assert first > bag_start  # the scene's latched topics come first
    node = make_master_replay(graph_bag, timing='realtime', context=ros_context)
    try:
        assert isinstance(node, ReplayNode)
        assert node._from_ns == first
    finally:
        node.destroy_node()


def _ttc_diagnostics(bag: Path) -> dict[str, str]:
    out: dict[str, str] = {}
    with BagReader(bag) as r:
        for m in r.messages([topics.DIAGNOSTICS.name]):
            for st in r.deserialize(m).status:
                if st.name == 'ttc':
                    out = {kv.key: kv.value for kv in st.values}
    return out


def test_lockstep_replay_of_a_graph_bag_drives_the_same_run(graph_bag: Path,
                                                            tmp_path: Path) -> None:
    rig = load_rig(None, 'paper', {'common': {'duration_s': 1.0, 't_from_s': 0.5}})
    bag = tmp_path / 'replayed'
    with leased_domain() as did:
        res = run_graph(rig, domain_id=did, layout='single', master=f'replay:{graph_bag}',
                        record_dir=bag, quiet=True)
    assert res.ok, res.error
    with BagReader(bag) as a, BagReader(graph_bag) as b:
        for topic in ('slave/joint_states', 'master/joint_states'):
            sa, sb = a.joint_states(topic), b.joint_states(topic)
            np.testing.assert_array_equal(sa.position, sb.position)
            np.testing.assert_array_equal(sa.stamp_ns, sb.stamp_ns)
    assert not any(k.startswith('rejected.') for k in _ttc_diagnostics(bag))


def test_realtime_replay_of_a_graph_bag_is_taken(graph_bag: Path, tmp_path: Path) -> None:
    rig = load_rig(None, 'paper', {'common': {'duration_s': 0.5, 't_from_s': 0.2,
                                              'timing': 'realtime', 'rate_hz': 100.0}})
    bag = tmp_path / 'replayed'
    with leased_domain() as did:
        res = run_graph(rig, domain_id=did, master=f'replay:{graph_bag}', record_dir=bag,
                        quiet=True)
    assert res.ok, res.error
    diag = _ttc_diagnostics(bag)
    assert not any(k.startswith('rejected.') for k in diag), diag
    assert int(diag['commands']) > 0
