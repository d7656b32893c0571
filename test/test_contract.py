"""The real-slave contract (docs/real-slave.md), driven by the package's example realtime
driver as a real robot's driver would connect: its own process, its own steady rate (half
the rig's), its own joint order (reversed), ROS-clock stamps, a late start, and a kill.

Rates are low (a 100 Hz driver against a 200 Hz rig, the 500 Hz / 1 kHz of the issue scaled
down) so that the test holds on a busy 2-core host; nothing asserts a rate or a latency.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teleop_ndob_ros import topics
from teleop_ndob_ros.bag import BagReader
from teleop_ndob_ros.config import load_rig
from teleop_ndob_ros.graph.runner import run_graph

pytestmark = pytest.mark.ros

RIG_HZ = 200.0
DRIVER_HZ = 100.0
LATE_S = 3.0
INITIAL_Q = (0.2, 1.3)
#: the kill test kills the driver after this many commands
KILL_AFTER = 150


class LateDriver:
    """The example driver as its own process, started ``LATE_S`` after the rig's go."""

    def __init__(self, domain_id: int, log: Path) -> None:
        self.domain_id = domain_id
        self.log = log
        self.proc: subprocess.Popen[bytes] | None = None
        self.started_ns = 0  # ROS (system) time the driver process was started
        self.started = threading.Event()
        self._timer: threading.Timer | None = None

    def on_started(self, _info: dict[str, Any]) -> None:
        self._timer = threading.Timer(LATE_S, self._start)
        self._timer.start()

    def _start(self) -> None:
        self.started_ns = time.time_ns()
        env = {**os.environ, 'ROS_DOMAIN_ID': str(self.domain_id),
               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'teleop_ndob_ros.drivers.example_driver', '--ros-args',
             '-p', f'rate_hz:={DRIVER_HZ}',
             '-p', f'initial_q_rad:=[{INITIAL_Q[0]}, {INITIAL_Q[1]}]'],
            env=env, stdout=open(self.log, 'wb'), stderr=subprocess.STDOUT)  # noqa: SIM115
        self.started.set()

    def stop(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer.join()
        if self.proc is not None:
            _stop(self.proc)


def _stop(driver: subprocess.Popen[bytes]) -> None:
    if driver.poll() is None:
        driver.send_signal(signal.SIGINT)
        try:
            driver.wait(10)
        except subprocess.TimeoutExpired:
            driver.kill()
            driver.wait(5)


def _last_status(reader: BagReader, node: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for m in reader.messages([topics.DIAGNOSTICS.name]):
        for st in reader.deserialize(m).status:
            if st.name == node:
                out = {kv.key: kv.value for kv in st.values}
    return out


def _run(tmp_path: Path, domain_id: int, duration_s: float,
         on_poll: Any = None) -> tuple[Any, Path, LateDriver, int]:
    rig = load_rig(None, 'paper', {'common': {'timing': 'realtime', 'rate_hz': RIG_HZ,
                                              'duration_s': duration_s,
                                              't_from_s': duration_s / 2}})
    driver = LateDriver(domain_id, tmp_path / 'driver.log')
    bag = tmp_path / 'bag'
    t0 = time.time_ns()
    try:
        res = run_graph(rig, slave='external', timing='realtime', domain_id=domain_id,
                        record_dir=bag, quiet=True, on_started=driver.on_started,
                        on_poll=on_poll(driver) if on_poll else None)
    finally:
        driver.stop()
    return res, bag, driver, t0


def test_example_driver_connects_as_it_is(tmp_path: Path, domain_id: int) -> None:
    res, bag, driver, t0 = _run(tmp_path, domain_id, duration_s=14.0)
    t_end = time.time_ns()
    log = (tmp_path / 'driver.log').read_text()
    assert res.ok, res.error
    assert 'slave_sim' not in res.node_exit_codes
    with BagReader(bag) as r:
        start = next(iter(r.messages([topics.RIG_START.name])))
        t_start = r.deserialize(start)
        start_ns = t_start.sec * 1_000_000_000 + t_start.nanosec
        s = r.joint_states(topics.SLAVE_STATE.name)
        m = r.joint_states(topics.MASTER_STATE.name)
        est = r.joint_states(topics.DISTURBANCE_ESTIMATE.name)
        cmd = r.float64_arrays(topics.SLAVE_COMMAND.name)
        ndob, ttc = _last_status(r, 'ndob'), _last_status(r, 'ttc')
    # the driver's own joint order, its own ROS-clock stamps, its late start
    assert s.names == ('joint2', 'joint1')
    assert t0 <= start_ns < s.stamp_ns[0] <= s.stamp_ns[-1] <= t_end
    assert s.stamp_ns[0] - start_ns >= 0.9 * LATE_S * 1e9
    # accepted as they come: nothing rejected, an estimate for the driver's samples
    for status in (ndob, ttc):
        assert not [k for k in status if k.startswith('rejected.')], status
    # (each subscriber matches the late driver after its own discovery: compare from the
    # recorder's first sample on)
    both = est.stamp_ns[est.stamp_ns >= s.stamp_ns[0]]
    assert set(both) <= set(s.stamp_ns) and len(both) >= 0.25 * len(s.stamp_ns)
    # the master started where the slave was (master joint i <-> joints[i]), at rest
    np.testing.assert_allclose(m.position[0], INITIAL_Q, atol=1e-12)
    np.testing.assert_allclose(m.velocity[0], 0.0, atol=1e-12)
    assert m.stamp_ns[0] >= driver.started_ns
    # commands flowed once the driver did; the TTC names the pair it used, never a stale one
    assert len(cmd.t_ns) > 0 and cmd.t_ns[0] >= driver.started_ns
    assert {'pair_slave_stamp', 'pair_master_stamp', 'pair_offset_us'} <= set(ttc), ttc
    assert abs(float(ttc['pair_offset_max_us'])) <= 1e6 * load_rig().ttc.state_timeout_s
    assert driver.proc is not None and driver.proc.returncode == 0, log
    assert 'commands' in log, log


def test_killed_driver_fails_the_run_naming_the_slave_stream(tmp_path: Path,
                                                            domain_id: int) -> None:
    killed: list[int] = []

    def on_poll(driver: LateDriver) -> Any:
        def poll(coord: Any) -> None:
            # by its cause: once commands flow (the driver is up and controlled) and the
            # recorder has the driver's stream (each subscriber discovers the late driver on
            # its own: under load the recorder had not matched it after 150 commands), kill it
            if killed or driver.proc is None or coord.commands < KILL_AFTER:
                return
            seen = coord.recorder_counters().get('/' + topics.SLAVE_STATE.name)
            if seen is not None and seen.received > 0:
                killed.append(time.time_ns())
                driver.proc.kill()
        return poll

    res, bag, _, _ = _run(tmp_path, domain_id, duration_s=16.0, on_poll=on_poll)
    assert killed, 'the driver was not killed'
    with BagReader(bag) as r:
        s = r.joint_states(topics.SLAVE_STATE.name)
        cmd = r.float64_arrays(topics.SLAVE_COMMAND.name)
        ttc = _last_status(r, 'ttc')
    # found by its cause: the slave stream ends at the kill, the TTC stops for it
    assert s.stamp_ns[-1] <= killed[0] + 50_000_000  # the driver's own stamps end at the kill
    late = cmd.t_ns[cmd.t_ns > killed[0]]
    assert late.size == 0 or late[-1] - killed[0] < 1e9, 'commands went on after the kill'
    assert 'slave/joint_states' in ttc.get('not_commanding_because', ''), ttc
    # the verdict: the run fails and names the stream that stopped
    assert res.exit_code != 0, 'the run exited 0 after the slave driver died'
    assert res.verdict is not None, res.error
    failed = [f.message for f in res.verdict.findings if f.severity == 'failed']
    assert any('slave/joint_states' in m for m in failed), (res.error, failed)


def test_an_external_slave_starts_the_master_where_it_is_and_home_is_an_option() -> None:
    import argparse

    from teleop_ndob_ros.cli.run import add_arguments
    from teleop_ndob_ros.graph.options import master_start

    rig = load_rig(None, 'paper')
    assert master_start(rig, slave='sim', home=False) is rig
    ext = master_start(rig, slave='external', home=False).master_sim
    assert ext.start_from_slave and not ext.home
    assert master_start(rig, slave='external', home=True).master_sim.home
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert p.parse_args(['--home']).home and not p.parse_args([]).home
