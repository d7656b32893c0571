"""Bilateral tele-operation in the ROS graph (docs/bilateral.md, "In the ROS graph"): the
lockstep graph with force feedback equals the offline loop (``simulate_discrete``, the same
core objects) with and without TDPA and with a feedback delay; with ``K_f = 0`` the graph
records what the unilateral graph records, bit for bit; the bag carries the felt torque and
the feedback channel's energy, and ``metrics`` reports transparency and the perceived
impedance from it; a bad ``K_f`` set live is refused, named and counted."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _bag_helpers import tagless_payloads
from _ros_helpers import make_node, rig_for
from rclpy.parameter import Parameter

from teleop_ndob_ros import topics
from teleop_ndob_ros.analysis.metrics import bag_metrics
from teleop_ndob_ros.bag import BagReader
from teleop_ndob_ros.core.simulation import SimResult, simulate_discrete
from teleop_ndob_ros.domains import leased_domain
from teleop_ndob_ros.graph.result import RunResult
from teleop_ndob_ros.graph.runner import run_graph
from teleop_ndob_ros.nodes.master_sim import MasterSimNode
from teleop_ndob_ros.params import RigParams
from teleop_ndob_ros.scenario import loop_setup

pytestmark = pytest.mark.ros

DURATION_S = 1.0
TOL = 1e-9
#: the run's data topics (diagnostics carry wall-clock timing)
DATA_TOPICS = [t.name for t in (*topics.GRAPH_TOPICS, *topics.BILATERAL_TOPICS)
               if t is not topics.DIAGNOSTICS]


def _rig(duration_s: float = DURATION_S, link: dict[str, Any] | None = None,
         **feedback: Any) -> RigParams:
    fb = {f'feedback.{k}': v for k, v in feedback.items()}
    over: dict[str, Any] = {'common': {'duration_s': duration_s, 't_from_s': duration_s / 2,
                                       'timing': 'lockstep'}}
    if fb:
        over['master_sim'] = {'feedback.enabled': True, **fb}
    if link:
        over['link'] = {'enabled': True, **link}
    return rig_for(**over)


def _run(rig: RigParams, bag: Path, *, single: bool) -> RunResult:
    with leased_domain() as did:
        res = run_graph(rig, domain_id=did, record_dir=bag, quiet=True, single_process=single)
    assert res.ok, res.error
    return res


def _check_against_offline(bag: Path, off: SimResult) -> None:
    n = len(off.t)
    with BagReader(bag) as r:
        assert not r.incomplete
        for topic, want in (('master/joint_states', off.q_m), ('slave/joint_states', off.q)):
            got = r.joint_states(topic).position
            assert got.shape == (n, 2), topic
            err = float(np.max(np.abs(got - want)))
            assert err <= TOL, f'{topic}: max |dq| = {err:.3e} rad'
        for topic, key in ((topics.FEEDBACK_TORQUE, 'tau_fb'), (topics.HUMAN_FELT, 'tau_felt'),
                           (topics.TDPA_ENERGY, 'energy_W'), (topics.TDPA_DAMPING, 'alpha'),
                           (topics.TDPA_DISSIPATED, 'energy_dissipated')):
            got = r.float64_arrays(topic.name).data
            assert got.shape == (n, 2), topic.name
            np.testing.assert_allclose(got, off.extras[key], rtol=0, atol=TOL,
                                       err_msg=topic.name)
        tau = r.float64_arrays(topics.SLAVE_COMMAND.name).data
        np.testing.assert_allclose(tau, off.tau, rtol=0, atol=1e-6)


@pytest.fixture(scope='module')
def feedback_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[RigParams, Path]]:
    rig = _rig(gain=0.4)
    bag = tmp_path_factory.mktemp('bilateral') / 'bag'
    _run(rig, bag, single=False)  # one process per node: the topics really cross
    yield rig, bag


def test_feedback_graph_equals_offline(feedback_run: tuple[RigParams, Path]) -> None:
    rig, bag = feedback_run
    off = simulate_discrete(loop_setup(rig))
    assert np.max(np.abs(off.extras['tau_fb'])) > 1.0  # the master really felt something
    assert np.max(np.abs(off.q_m - simulate_discrete(loop_setup(_rig())).q_m)) > 1e-4
    _check_against_offline(bag, off)


@pytest.mark.parametrize('feedback', [
    {'gain': 0.4, 'tdpa': 'one_port'},
    {'gain': 0.4, 'tdpa': 'two_port', 'delay_steps': 7},
    # the master's samples across the lossy link node, d̂ back on the loopback
    {'gain': 0.4, 'tdpa': 'one_port', 'delay_steps': 4, 'over_link': False,
     'link': {'delay_ms': 5.0, 'loss_pct': 10.0, 'seed': 3}}],
    ids=['one_port', 'two_port_delay7', 'one_port_with_link_loopback'])
def test_tdpa_and_delayed_feedback_graph_equals_offline(tmp_path: Path,
                                                        feedback: dict[str, Any]) -> None:
    rig = _rig(**feedback)
    off = simulate_discrete(loop_setup(rig))
    assert np.max(off.extras['energy_dissipated']) > 0.0  # the controller acted
    _run(rig, tmp_path / 'bag', single=True)
    _check_against_offline(tmp_path / 'bag', off)


#: a link with delay, jitter and loss: both directions cross it, each with its own draws
LOSSY_LINK = {'delay_ms': 5.0, 'jitter': 'uniform', 'jitter_ms': 4.0, 'loss_pct': 15.0,
              'seed': 3}


@pytest.mark.parametrize('tdpa', ['one_port', 'two_port'])
def test_feedback_over_the_seeded_link_graph_equals_offline(tmp_path: Path, tdpa: str) -> None:
    rig = _rig(gain=0.4, tdpa=tdpa, link=LOSSY_LINK)
    setup = loop_setup(rig)
    assert setup.feedback is not None and setup.feedback.link is not None
    assert setup.feedback.link_seed == LOSSY_LINK['seed'] + 1  # its own draws
    off = simulate_discrete(setup)
    # the path is the link, not the loopback: the same rig with d̂ sent back directly differs
    loopback = simulate_discrete(loop_setup(_rig(gain=0.4, tdpa=tdpa, link=LOSSY_LINK,
                                                 over_link=False)))
    assert np.max(np.abs(off.extras['tau_fb'] - loopback.extras['tau_fb'])) > 1e-3
    _run(rig, tmp_path / 'bag', single=True)
    _check_against_offline(tmp_path / 'bag', off)


def test_the_intended_circle_on_a_urdf_arm_graph_equals_offline(tmp_path: Path) -> None:
    """``human_force.intended_path: circle`` on the UR5 (ur5_payload): the node's operator
    pulls the leader's hand onto the circle from the parameters, as ``simulate`` does."""
    pytest.importorskip('pinocchio')
    over: dict[str, Any] = {
        'common': {'duration_s': DURATION_S, 't_from_s': DURATION_S / 2,
                   'timing': 'lockstep'},
        'master_sim': {'feedback.enabled': True, 'feedback.gain': 0.05},
        'human_force': {'intended_path': 'circle', 'circle.radius_m': 0.05,
                        'circle.period_s': 4.0}}
    rig = rig_for('ur5_payload', **over)
    off = simulate_discrete(loop_setup(rig))
    # the circle, not the master's own path, is what the operator meant: it felt the pull
    model = simulate_discrete(loop_setup(rig_for('ur5_payload', **{
        **over, 'human_force': {'intended_path': 'model'}})))
    assert np.max(np.abs(off.q_m - model.q_m)) > 1e-4
    assert np.max(np.abs(off.extras['tau_felt'])) > 0.1
    _run(rig, tmp_path / 'bag', single=True)
    n = len(off.t)
    with BagReader(tmp_path / 'bag') as r:
        assert not r.incomplete
        for topic, want in (('master/joint_states', off.q_m), ('slave/joint_states', off.q)):
            got = r.joint_states(topic).position
            assert got.shape == (n, 6), topic
            np.testing.assert_allclose(got, want, rtol=0, atol=TOL, err_msg=topic)
        for topic, key in ((topics.FEEDBACK_TORQUE, 'tau_fb'), (topics.HUMAN_FELT, 'tau_felt')):
            np.testing.assert_allclose(r.float64_arrays(topic.name).data, off.extras[key],
                                       rtol=0, atol=TOL, err_msg=topic.name)


def _payloads(bag: Path) -> dict[str, list[bytes]]:
    return tagless_payloads(bag, DATA_TOPICS)


def test_zero_gain_graph_records_the_unilateral_graph_bit_for_bit(tmp_path: Path) -> None:
    _run(_rig(0.5), tmp_path / 'uni', single=True)
    _run(_rig(0.5, gain=0.0), tmp_path / 'zero', single=True)
    uni, zero = _payloads(tmp_path / 'uni'), _payloads(tmp_path / 'zero')
    bil = {'/' + t.name for t in topics.BILATERAL_TOPICS}
    assert not bil & set(uni)
    assert bil <= set(zero)  # the operator model ran, felt nothing
    assert sorted(uni) == sorted(set(zero) - bil)
    for topic in uni:
        assert uni[topic] == zero[topic], topic
    today = simulate_discrete(loop_setup(_rig(0.5)))  # today's offline loop, unilateral
    with BagReader(tmp_path / 'zero') as r:
        assert not np.any(r.float64_arrays(topics.HUMAN_FELT.name).data)
        np.testing.assert_array_equal(r.joint_states('master/joint_states').position,
                                      today.q_m)
        np.testing.assert_array_equal(r.joint_states('slave/joint_states').position, today.q)


def test_the_bag_carries_the_energy_topics_and_metrics_report_transparency(
        feedback_run: tuple[RigParams, Path]) -> None:
    rig, bag = feedback_run
    n = round(DURATION_S * rig.common.rate_hz) + 1
    with BagReader(bag) as r:
        recorded = {name.lstrip('/') for name in r.topics}
        for t in topics.BILATERAL_TOPICS:
            assert t.name in recorded, t.name
            assert r.float64_arrays(t.name).data.shape == (n, 2), t.name
    m = bag_metrics(bag)
    tr = m['transparency']
    assert tr['feedback_gain'] == 0.4 and tr['tdpa'] == 'off'
    off = simulate_discrete(loop_setup(rig))
    from teleop_ndob_ros.analysis.bilateral import bilateral_metrics

    want = bilateral_metrics(off, feedback_gain=0.4, t_from_s=rig.common.t_from_s)
    for key in ('felt_rms_Nm', 'felt_rms_error_Nm', 'felt_disturbance_correlation'):
        np.testing.assert_allclose(tr[key], want['transparency'][key], rtol=1e-9)
    # the impedance the operator perceives, fitted to the bag's felt torque on the master's
    # samples, and the one the slave side renders: simulate's figures
    imp = m['impedance']
    assert set(imp) == set(want['impedance']) == {'perceived', 'rendered'}
    for kind in ('perceived', 'rendered'):
        got, ref = imp[kind], want['impedance'][kind]
        assert got is not None and ref is not None, kind
        assert set(got) == set(ref), kind
        for key in ref:
            np.testing.assert_allclose(np.array(got[key], dtype=float),
                                       np.array(ref[key], dtype=float), rtol=0, atol=TOL,
                                       err_msg=f'{kind}.{key}')
    assert np.max(np.abs(imp['perceived']['stiffness_Nm_per_rad'])) > 0.0  # it felt a load


def test_a_bad_live_feedback_gain_is_refused_named_and_counted(ros_context: Any, executor: Any,
                                                               tmp_path: Path) -> None:
    node = make_node(MasterSimNode, ros_context, _rig(gain=0.4), tmp_path, executor)
    d = node.describe_parameter('feedback.gain')
    assert not d.read_only and d.floating_point_range[0].to_value == 10.0
    bad = node.set_parameters([Parameter('feedback.gain', value=12.5)])[0]
    assert not bad.successful
    assert node.bilateral.setup.gain == 0.4 and node.params.feedback.gain == 0.4
    assert node.live_rejected == {'feedback.gain': 1}
    assert node.diagnostic_values()['rejected_live.feedback.gain'] == '1'
    ok = node.set_parameters([Parameter('feedback.gain', value=0.1)])[0]
    assert ok.successful, ok.reason
    assert node.bilateral.setup.gain == 0.1 and node.params.feedback.gain == 0.1
    assert node.live_rejected == {'feedback.gain': 1}


def test_master_sim_takes_the_rigs_link_for_the_way_back(ros_context: Any, executor: Any,
                                                         tmp_path: Path) -> None:
    node = make_node(MasterSimNode, ros_context, _rig(gain=0.4, link=LOSSY_LINK), tmp_path,
                     executor)
    assert node.bilateral is not None and node.bilateral.link is not None
    s = node.bilateral.link.settings
    assert (s.delay_s, s.jitter_s, s.loss_prob) == (0.005, 0.004, 0.15)
    assert node.bilateral.link.seed == LOSSY_LINK['seed'] + 1
    d = node.diagnostic_values()
    assert d['feedback_path'] == 'link' and d['feedback_link.sent'] == '0'


def test_a_live_feedback_gain_without_feedback_is_refused(ros_context: Any, executor: Any,
                                                          tmp_path: Path) -> None:
    node = make_node(MasterSimNode, ros_context, _rig(), tmp_path, executor)
    res = node.set_parameters([Parameter('feedback.gain', value=0.5)])[0]
    assert not res.successful and 'feedback.enabled is false' in res.reason
    assert node.live_rejected == {'feedback.gain': 1}


@pytest.mark.parametrize('link', [None, {'delay_ms': 30.0, 'loss_pct': 10.0, 'seed': 5}],
                         ids=['loopback', 'over_link'])
def test_realtime_feedback_runs_and_one_port_tdpa_keeps_the_observed_energy_non_negative(
        tmp_path: Path, link: dict[str, Any] | None) -> None:
    over: dict[str, Any] = {
        'common': {'duration_s': 1.5, 't_from_s': 0.5, 'timing': 'realtime',
                   'rate_hz': 100.0},
        'master_sim': {'feedback.enabled': True, 'feedback.gain': 0.4,
                       'feedback.tdpa': 'one_port'}}
    if link is not None:  # both directions over the link, d̂ sent at the tick's ROS time
        over['link'] = {'enabled': True, **link}
    bag = tmp_path / 'rt'
    _run(rig_for(**over), bag, single=False)
    with BagReader(bag) as r:
        felt = r.float64_arrays(topics.HUMAN_FELT.name).data
        W = r.float64_arrays(topics.TDPA_ENERGY.name).data
        fb = r.float64_arrays(topics.FEEDBACK_TORQUE.name).data
    assert len(felt) > 10 and len(W) > 10
    assert np.max(np.abs(fb)) > 1.0 and np.max(np.abs(felt)) > 0.0  # both ends acted
    assert np.min(W) >= -1e-9  # Hannaford & Ryu's controller: W >= 0 after it, to rounding


def test_the_lockstep_chain_waits_for_the_feedback_topics() -> None:
    from teleop_ndob_ros.nodes.coordinator import blame, chain

    order = [t for t, _ in chain(feedback=True)]
    assert order.index(topics.MASTER_STATE) < order.index(topics.HUMAN_FELT) < order.index(
        topics.MASTER_ACCEL) < order.index(topics.SLAVE_COMMAND)
    assert set(topics.BILATERAL_TOPICS) <= set(order)
    # the operator did not answer sample 3: human_force is named, not master_sim
    counts = {t.name: 4 for t in order} | {topics.HUMAN_FELT.name: 3}
    assert blame(counts, 3, chain(feedback=True)) == ('human_force', topics.HUMAN_FELT.name)
    assert chain(feedback=False) == chain()
