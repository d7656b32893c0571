"""The whole graph in lockstep equals the offline loop (``simulate_discrete``) step for step,
read back from the recorded bag; runs are repeatable; ``--slave external`` drives a stand-in
driver that is not slave_sim."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _bag_helpers import tagless_payloads
from _standin_driver import standin_driver

from teleop_ndob_ros import topics
from teleop_ndob_ros.analysis.run_metrics import analyse_run
from teleop_ndob_ros.bag import BagReader, read_run_record
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core.simulation import SimResult, simulate_discrete
from teleop_ndob_ros.domains import leased_domain
from teleop_ndob_ros.graph.result import RunResult
from teleop_ndob_ros.graph.runner import run_graph
from teleop_ndob_ros.scenario import loop_setup

pytestmark = pytest.mark.ros

DURATION_S = 2.0
TOL_RAD = 1e-9
#: topics whose payloads are the run's data (diagnostics carry wall-clock timing).
DATA_TOPICS = [t.name for t in topics.GRAPH_TOPICS if t is not topics.DIAGNOSTICS]


def _rig(**common: Any) -> Any:
    return load_rig(None, 'paper', {'common': {'duration_s': DURATION_S, 't_from_s': 1.0,
                                               'timing': 'lockstep', **common}})


def _check_against_offline(bag: Path, res: SimResult) -> None:
    n = len(res.t)
    with BagReader(bag) as r:
        assert not r.incomplete
        for topic, want in (('master/joint_states', res.q_m), ('slave/joint_states', res.q)):
            s = r.joint_states(topic)
            assert s.position.shape == (n, 2), topic
            err = float(np.max(np.abs(s.position - want)))
            assert err <= TOL_RAD, f'{topic}: max |dq| = {err:.3e} rad'
        cmd = r.float64_arrays(topics.SLAVE_COMMAND.name).data
        assert cmd.shape == (n, 2)
        np.testing.assert_allclose(cmd, res.tau, rtol=0, atol=1e-6)


def _payloads(bag: Path) -> dict[str, list[bytes]]:
    return tagless_payloads(bag, DATA_TOPICS)


@pytest.fixture(scope='module')
def offline() -> SimResult:
    return simulate_discrete(loop_setup(_rig()))


@pytest.fixture(scope='module')
def multi_process_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[RunResult,
                                                                                  Path]]:
    bag = tmp_path_factory.mktemp('lockstep') / 'bag'
    with leased_domain() as did:
        res = run_graph(_rig(), domain_id=did, record_dir=bag, quiet=True, analyse=analyse_run)
    yield res, bag


def test_multi_process_lockstep_equals_offline(multi_process_run: tuple[RunResult, Path],
                                              offline: SimResult) -> None:
    res, bag = multi_process_run
    assert res.ok, res.error
    assert res.steps == len(offline.t)
    assert all(rc == 0 for rc in res.node_exit_codes.values()), res.node_exit_codes
    _check_against_offline(bag, offline)
    assert res.metrics is not None and res.metrics['samples'] > 0
    # the rig stepped on the normal scheduler, the default (nodes/rt.py); the record says so
    assert res.lockstep_sched == 'normal'
    assert (read_run_record(bag) or {}).get('lockstep_sched') == 'normal'


def test_two_lockstep_runs_record_identical_data(multi_process_run: tuple[RunResult, Path],
                                                 tmp_path: Path, domain_id: int) -> None:
    # ... the second on SCHED_BATCH: how the processes are scheduled changes how fast a
    # lockstep run goes, never what it records
    _, first = multi_process_run
    second = tmp_path / 'again'
    res = run_graph(_rig(lockstep_sched='batch'), domain_id=domain_id, record_dir=second,
                    quiet=True)
    assert res.ok, res.error
    assert res.lockstep_sched == 'batch'
    assert (read_run_record(second) or {}).get('lockstep_sched') == 'batch'
    a, b = _payloads(first), _payloads(second)
    assert sorted(a) == sorted(b)
    for topic in a:
        assert a[topic] == b[topic], topic


def test_single_process_lockstep_equals_offline(offline: SimResult, tmp_path: Path,
                                                domain_id: int) -> None:
    bag = tmp_path / 'single'
    res = run_graph(_rig(), single_process=True, domain_id=domain_id, record_dir=bag,
                    quiet=True)
    assert res.ok, res.error
    assert res.node_exit_codes == dict.fromkeys(res.node_exit_codes)  # all in-process
    _check_against_offline(bag, offline)


def test_single_threaded_executor_gives_the_same_run(offline: SimResult, tmp_path: Path,
                                                     domain_id: int) -> None:
    rig = load_rig(None, 'paper', {'common': {'duration_s': 0.3, 't_from_s': 0.1}})
    bag = tmp_path / 'st'
    res = run_graph(rig, single_process=True, executor='single_threaded',
                    domain_id=domain_id, record_dir=bag, quiet=True)
    assert res.ok, res.error
    with BagReader(bag) as r:
        q = r.joint_states('slave/joint_states').position
    np.testing.assert_array_equal(q, offline.q[:len(q)])


def test_external_slave_standin_driver(tmp_path: Path, domain_id: int) -> None:
    rig = _rig(duration_s=0.5, t_from_s=0.2)
    bag = tmp_path / 'ext'
    with standin_driver(rig, tmp_path, domain_id) as driver:
        res = run_graph(rig, slave='external', domain_id=domain_id, record_dir=bag,
                        quiet=True, analyse=analyse_run)
    assert res.ok, res.error
    assert 'slave_sim' not in res.node_exit_codes
    # A real slave has no ground truth: the run is scored, the estimation error unknown.
    assert res.metrics is not None, res.metrics_error
    assert res.metrics['estimation_norm_max'] is None and res.metrics['samples'] > 0
    n = round(0.5 * rig.common.rate_hz) + 1
    assert res.steps == n
    assert driver['returncode'] == 0
    assert f'commands {n}' in driver['stdout']
    with BagReader(bag) as r:
        s = r.joint_states('slave/joint_states')
        assert s.names == ('joint2', 'joint1')
        assert len(s.t_ns) == n
        assert 'slave/disturbance' not in {t.lstrip('/') for t in r.topics if
                                          r.topics[t].message_count}


def test_a_refused_sample_ends_the_lockstep_step_naming_the_refusal(tmp_path: Path,
                                                                    domain_id: int) -> None:
    """A driver's state with a NaN position is refused by the NDOB and the TTC; in lockstep
    that sample is sent once, so the step waits for an estimate that never comes. The run
    ends at that step with the refusal (node, topic, reason, value), not a wait for ever;
    nothing reaches the slave for that step."""
    rig = _rig(duration_s=0.5, t_from_s=0.2)
    bad_k = 20
    with standin_driver(rig, tmp_path, domain_id, nan_at=bad_k) as driver:
        res = run_graph(rig, slave='external', domain_id=domain_id,
                        record_dir=tmp_path / 'nan', quiet=True, step_timeout_s=1.0)
    assert not res.ok
    assert res.error is not None
    assert f'lockstep step {bad_k} ' in res.error, res.error
    assert 'cannot complete: ndob refused its input on slave/joint_states (non_finite)' \
        in res.error, res.error
    assert 'nan' in res.error.lower()
    assert res.failed_node == 'ndob'
    assert f'commands {bad_k}' in driver['stdout']  # commands 0 … k-1: none for sample k


def test_lockstep_without_the_observer_records_every_estimate(tmp_path: Path) -> None:
    """With `--no-ndob` the TTC does not wait for the estimate; the coordinator does, so
    `ndob` cannot fall behind and drop slave samples from its depth-1 input (a 60 s run
    once recorded 58,654 estimates of 60,001). The run still equals the offline loop."""
    rig = load_rig(None, 'paper', {'common': {'duration_s': DURATION_S, 't_from_s': 1.0,
                                              'timing': 'lockstep'},
                                   'ttc': {'use_observer': False}})
    bag = tmp_path / 'no_ndob'
    with leased_domain() as did:
        res = run_graph(rig, domain_id=did, record_dir=bag, quiet=True)
    assert res.ok, res.error
    offline = simulate_discrete(loop_setup(rig))
    _check_against_offline(bag, offline)
    with BagReader(bag) as r:
        est = r.joint_states(topics.DISTURBANCE_ESTIMATE.name)
    assert est.effort.shape == (len(offline.t), 2)
    np.testing.assert_array_equal(est.effort, offline.d_hat)
