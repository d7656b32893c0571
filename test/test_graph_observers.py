"""The ``ndob`` node's observer choice (``observer: ndob|momentum|both``) in the lockstep
graph equals the offline loop with the same settings, every estimate topic included."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teleop_ndob_ros import topics
from teleop_ndob_ros.bag import BagReader
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.core.simulation import simulate_discrete
from teleop_ndob_ros.graph.runner import run_graph
from teleop_ndob_ros.scenario import loop_setup

pytestmark = pytest.mark.ros

DURATION_S = 0.5
TOL = 1e-9  # rad, and N m for the estimates (the offline run is the same arithmetic)


def _rig(**ndob: Any) -> Any:
    return load_rig(None, 'paper', {'common': {'duration_s': DURATION_S, 't_from_s': 0.1,
                                               'timing': 'lockstep'}, 'ndob': ndob})


def _effort(r: BagReader, topic: topics.Topic, n: int) -> np.ndarray:
    s = r.joint_states(topic.name)
    assert s.effort.shape == (n, 2), topic.name
    assert np.all(np.diff(s.stamp_ns) > 0), f'{topic.name}: one message per sample, in order'
    return s.effort


def test_both_observers_in_the_graph_equal_offline_with_swapped_roles(tmp_path: Path,
                                                                      domain_id: int) -> None:
    # The TTC cancels the momentum observer's estimate and the master is sent the NDOB's:
    # neither is the default, so each selection is seen to act.
    rig = _rig(observer='both', estimate_used='momentum', feedback_estimate='ndob',
               momentum_gain=10.0)
    bag = tmp_path / 'both'
    res = run_graph(rig, single_process=True, domain_id=domain_id, record_dir=bag, quiet=True)
    assert res.ok, res.error
    off = simulate_discrete(loop_setup(rig))
    n = len(off.t)
    ndob, mom = off.extras['d_hat_ndob'], off.extras['d_hat_momentum']
    assert np.max(np.abs(ndob - mom)) > 1e-3  # the paper L is not K_O I: they differ
    with BagReader(bag) as r:
        q = r.joint_states(topics.SLAVE_STATE.name).position
        np.testing.assert_allclose(q, off.q, rtol=0, atol=TOL)
        for topic, want in ((topics.DISTURBANCE_ESTIMATE, mom), (topics.ESTIMATE_MOMENTUM, mom),
                            (topics.ESTIMATE_NDOB, ndob), (topics.FEEDBACK_ESTIMATE, ndob)):
            np.testing.assert_allclose(_effort(r, topic, n), want, rtol=0, atol=TOL,
                                       err_msg=topic.name)


def test_momentum_observer_alone_in_the_graph_equals_offline(tmp_path: Path,
                                                             domain_id: int) -> None:
    rig = _rig(observer='momentum', momentum_gain=20.0)
    bag = tmp_path / 'momentum'
    res = run_graph(rig, single_process=True, domain_id=domain_id, record_dir=bag, quiet=True)
    assert res.ok, res.error
    off = simulate_discrete(loop_setup(rig))
    n = len(off.t)
    with BagReader(bag) as r:
        np.testing.assert_allclose(r.joint_states(topics.SLAVE_STATE.name).position, off.q,
                                   rtol=0, atol=TOL)
        for topic in (topics.DISTURBANCE_ESTIMATE, topics.FEEDBACK_ESTIMATE):
            np.testing.assert_allclose(_effort(r, topic, n), off.d_hat, rtol=0, atol=TOL)
        present = {t.lstrip('/') for t, info in r.topics.items() if info.message_count}
    # each observer's own topic only with 'both'
    assert topics.ESTIMATE_NDOB.name not in present
    assert topics.ESTIMATE_MOMENTUM.name not in present
