"""The lockstep graph with the ``link`` node equals the offline twin (``simulate`` with the
same link) to 1e-9, with a delay of N samples and seeded loss, and with outages that make
the ttc hold and resume; nothing the slave side receives or sends goes out of order."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teleop_ndob_ros import topics
from teleop_ndob_ros.bag import BagReader
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core.prediction import LinkedMaster
from teleop_ndob_ros.core.simulation import simulate_discrete
from teleop_ndob_ros.domains import leased_domain
from teleop_ndob_ros.graph.runner import run_graph
from teleop_ndob_ros.scenario import loop_setup

pytestmark = pytest.mark.ros

TOL = 1e-9
PERIOD_NS = 1_000_000
START_NS = 1_000_000_000  # start_time_s = 1


def _rig(duration_s: float, **link: Any) -> Any:
    ttc = {f'link.{k[4:]}': link.pop(k) for k in list(link) if k.startswith('ttc_')}
    return load_rig(None, 'paper', {'common': {'duration_s': duration_s, 't_from_s':
                                               duration_s / 2, 'timing': 'lockstep'},
                                    'link': {'enabled': True, **link}, 'ttc': ttc})


def _diagnostics(reader: BagReader) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for m in reader.messages([topics.DIAGNOSTICS.name]):
        for st in reader.deserialize(m).status:
            out[st.name] = {kv.key: kv.value for kv in st.values}
    return out


def _run_and_compare(tmp_path: Path, rig: Any) -> tuple[dict[str, dict[str, str]],
                                                         LinkedMaster]:
    res = simulate_discrete(loop_setup(rig))
    lm = res.meta['master_link']
    assert isinstance(lm, LinkedMaster)
    bag = tmp_path / 'bag'
    with leased_domain() as did:
        run = run_graph(rig, domain_id=did, record_dir=bag, quiet=True)
    assert run.ok, run.error
    n = len(res.t)
    with BagReader(bag) as r:
        cmd = r.float64_arrays(topics.SLAVE_COMMAND.name).data
        slave = r.joint_states(topics.SLAVE_STATE.name)
        linked = r.joint_states(topics.LINK_MASTER_STATE.name)
        live = r.joint_states(topics.MASTER_STATE.name)
        diag = _diagnostics(r)
    assert cmd.shape == (n, 2)
    np.testing.assert_allclose(cmd, res.tau, rtol=0, atol=TOL)
    np.testing.assert_allclose(slave.position, res.q, rtol=0, atol=TOL)
    # what crossed the link: exactly the samples the offline receiver took, in order,
    # with the master's own stamps and values
    got = linked.stamp_ns
    want = np.unique(np.array(lm.stamps)[np.array(lm.stamps) >= 0]) + START_NS
    np.testing.assert_array_equal(got, want)
    assert np.all(np.diff(got) > 0)
    k = (got - START_NS) // PERIOD_NS
    np.testing.assert_array_equal(linked.position, live.position[k])
    assert diag['link']['lost'] == str(lm.link.lost)
    assert diag['link']['delivered'] == str(len(got))
    return diag, lm


def test_lockstep_link_with_delay_and_loss_equals_offline(tmp_path: Path) -> None:
    rig = _rig(1.0, delay_ms=7.0, loss_pct=20.0, seed=3)
    diag, lm = _run_and_compare(tmp_path, rig)
    assert 150 < lm.link.lost < 250  # 20 % of 1001: the loss was there
    # the ttc measured the delay from the stamps: at least the 7 samples
    assert float(diag['ttc']['link.delay_ms_p50']) >= 7.0


def test_lockstep_link_down_then_up_holds_and_resumes_as_offline(tmp_path: Path) -> None:
    # Gilbert-Elliott outages: seed 5 gives 112 ms from 0.068 s and 386 ms from 1.89 s
    rig = _rig(2.5, delay_ms=5.0, loss_model='gilbert_elliott', ge_p_good_bad=0.0005,
               ge_p_bad_good=0.002, seed=5, ttc_master_timeout_s=0.1,
               ttc_master_blend_s=0.1)
    diag, lm = _run_and_compare(tmp_path, rig)
    holding = np.array(lm.holding)
    assert np.any(np.diff(holding.astype(int)) == 1) and np.any(np.diff(holding.astype(int))
                                                                  == -1)
    assert int(diag['ttc']['link.holds']) == int(np.sum(np.diff(holding.astype(int)) == 1))
    assert diag['ttc']['link.out_of_order'] == '0'


def test_realtime_link_never_delivers_early(tmp_path: Path) -> None:
    """Realtime on wall time: every sample crosses no sooner than the link's delay (a
    lower bound, whatever the machine's speed), and the metrics say so."""
    from teleop_ndob_ros.analysis.metrics import bag_metrics

    rig = load_rig(None, 'paper', {'common': {'duration_s': 2.0, 't_from_s': 1.0,
                                              'timing': 'realtime', 'rate_hz': 100.0},
                                   'link': {'enabled': True, 'delay_ms': 30.0}})
    bag = tmp_path / 'bag'
    with leased_domain() as did:
        run = run_graph(rig, domain_id=did, record_dir=bag, quiet=True)
    assert run.steps > 0, run.error
    with BagReader(bag) as r:
        linked = r.joint_states(topics.LINK_MASTER_STATE.name)
        sent = r.joint_states(topics.MASTER_STATE.name)
    # How many samples cross in 2 s of wall time depends on the machine's speed; that some
    # do, and only ones the master sent, does not.
    assert linked.stamp_ns.size > 0
    assert np.isin(linked.stamp_ns, sent.stamp_ns).all()
    assert np.all(np.diff(linked.stamp_ns) > 0)
    assert np.all(linked.t_ns - linked.stamp_ns >= 30_000_000)
    link = bag_metrics(bag, allow_incomplete=True)['link']
    assert link['delay_ms_p50'] >= 30.0 and link['delivered'] == linked.stamp_ns.size


def test_lockstep_link_with_jitter_and_reordering_equals_offline(tmp_path: Path) -> None:
    """Jitter up to 6 samples on a link that may reorder: the ttc counts and drops the
    samples older than its newest, exactly as the offline receiver does."""
    rig = _rig(1.0, delay_ms=2.0, jitter='uniform', jitter_ms=6.0, in_order=False, seed=4)
    res = simulate_discrete(loop_setup(rig))
    lm = res.meta['master_link']
    assert isinstance(lm, LinkedMaster) and lm.receiver.out_of_order > 20
    bag = tmp_path / 'bag'
    with leased_domain() as did:
        run = run_graph(rig, domain_id=did, record_dir=bag, quiet=True)
    assert run.ok, run.error
    with BagReader(bag) as r:
        cmd = r.float64_arrays(topics.SLAVE_COMMAND.name).data
        linked = r.joint_states(topics.LINK_MASTER_STATE.name)
        diag = _diagnostics(r)
    np.testing.assert_allclose(cmd, res.tau, rtol=0, atol=TOL)
    assert np.any(np.diff(linked.stamp_ns) < 0)  # the link did reorder
    assert diag['ttc']['link.out_of_order'] == str(lm.receiver.out_of_order)
    assert not any(k.startswith('rejected.') for k in diag['ttc'])


def test_realtime_link_down_then_up_live(tmp_path: Path) -> None:
    """Realtime: the link is taken down (loss 100 %) and brought back through the
    parameter service while the rig runs: the ttc holds, then resumes; what crosses and
    what is commanded stays in order."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    rig = load_rig(None, 'paper', {'common': {'duration_s': 4.0, 't_from_s': 1.0,
                                              'timing': 'realtime', 'rate_hz': 100.0},
                                   'link': {'enabled': True, 'delay_ms': 10.0},
                                   'ttc': {'link.master_timeout_s': 0.2}})
    state: dict[str, Any] = {}

    def on_poll(coord: Any) -> None:
        import time

        now = time.monotonic()
        if 'client' not in state:
            state['client'] = AsyncParameterClient(coord, 'link')
            state['t0'] = now
            state['futures'] = []
        for at_s, loss in ((1.0, 100.0), (2.2, 0.0)):
            if now - state['t0'] >= at_s and loss not in state:
                state[loss] = True
                state['futures'].append(state['client'].set_parameters(
                    [Parameter('loss_pct', value=loss)]))

    bag = tmp_path / 'bag'
    with leased_domain() as did:
        run = run_graph(rig, domain_id=did, record_dir=bag, quiet=True, on_poll=on_poll)
    assert run.steps > 0, run.error
    assert all(f.done() and f.result().results[0].successful for f in state['futures'])
    with BagReader(bag) as r:
        linked = r.joint_states(topics.LINK_MASTER_STATE.name)
        cmd = r.float64_arrays(topics.SLAVE_COMMAND.name)
        diag = _diagnostics(r)
    assert np.all(np.diff(linked.stamp_ns) > 0)
    assert np.all(np.diff(cmd.t_ns) >= 0)
    gaps = np.diff(linked.stamp_ns)
    assert gaps.max() > 0.3e9  # the link was down
    assert int(diag['ttc']['link.holds']) >= 1  # the outage
    assert diag['ttc']['link.holding'] == 'false'  # resumed
    assert float(diag['link']['loss_pct_measured']) > 5.0
