"""BENCHMARK BASELINES ONLY: what the bench's figures are divided by, measured in the same run.

* :func:`measure_roundtrip`: a bare two-process ping-pong (``rclpy_roundtrip_us``): the same
  executor (EventsExecutor) and the rig's QoS, no work on either side;
* :func:`measure_bare_chain`: the lockstep step's hops with no work per hop: relay nodes on
  the rig's topics, types and subscriptions, hosted as the rig's layout hosts its nodes; each
  relay publishes its prebuilt outputs as soon as its inputs of the step are in (the
  denominator of ``lockstep_efficiency``);

and the bag baselines in :mod:`.bag_baselines`.

Run as ``python -m teleop_ndob_ros.bench.baselines echo|relay ...`` for the child processes.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .. import topics as tp
from .teardown import host_until_stopped, stop_graph

PING, PONG = '_bench/ping', '_bench/pong'
#: wait at most this long for a child's endpoints to match (s)
MATCH_TIMEOUT_S = 60.0


def _env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    return env


def _msg_class(type_name: str) -> Any:
    import importlib

    pkg, _, cls = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), cls)


def _sample(type_name: str) -> Any:
    """A message of the rig's size: two joints, a tag-sized frame id or label."""
    from builtin_interfaces.msg import Time

    msg = _msg_class(type_name)()
    if type_name == tp.JOINT_STATE:
        msg.name = ['joint1', 'joint2']
        msg.position = msg.velocity = msg.effort = [0.1, 0.2]
        msg.header.frame_id = 'tg1:' + '0' * 32
    elif type_name == tp.FLOAT64_ARRAY:
        from std_msgs.msg import MultiArrayDimension

        msg.data = [0.1, 0.2]
        msg.layout.dim = [MultiArrayDimension(label='tg1:' + '0' * 53, size=2, stride=2)]
    elif type_name == tp.CLOCK_TYPE:
        msg.clock = Time(sec=1, nanosec=0)
    return msg


def _sub_qos() -> Any:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    # the rig's checked lockstep inputs: KEEP_ALL, RELIABLE (nodes/auth.py)
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)  # type: ignore[no-untyped-call]


# -- round trip -------------------------------------------------------------------------------
def _echo(domain_id: int) -> int:
    """Child: every ``ping`` back on ``pong`` until SIGINT."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    from ..nodes.qos import pub_qos

    rclpy.init(domain_id=domain_id)
    node = rclpy.create_node('bench_echo', start_parameter_services=False)
    msg = _sample(tp.JOINT_STATE)
    pub = node.create_publisher(type(msg), PONG, pub_qos(tp.SLAVE_STATE))
    node.create_subscription(type(msg), PING, lambda _d: pub.publish(msg), _sub_qos(),
                             raw=True)
    ex = EventsExecutor()
    ex.add_node(node)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ex.remove_node(node)
        node.destroy_node()  # type: ignore[no-untyped-call]
        rclpy.try_shutdown()
    return 0


def measure_roundtrip(duration_s: float) -> dict[str, float]:
    """A bare ping-pong with a child process: median and p99 round trip (us), and the
    in-process hop cost (:func:`teleop_ndob_ros.graph.calibrate.hop_cost_us`) of this
    process in the same moment."""
    import numpy as np
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    from ..domains import leased_domain
    from ..graph.calibrate import hop_cost_us
    from ..nodes.qos import pub_qos

    with leased_domain() as did:
        child = subprocess.Popen([sys.executable, '-m', __name__, 'echo', str(did)],
                                 env=_env(did), stdin=subprocess.DEVNULL)
        ctx = Context()
        rclpy.init(context=ctx, domain_id=did)
        node = rclpy.create_node('bench_ping', context=ctx, start_parameter_services=False)
        ex = EventsExecutor(context=ctx)
        try:
            msg = _sample(tp.JOINT_STATE)
            pub = node.create_publisher(type(msg), PING, pub_qos(tp.SLAVE_STATE))
            times: list[int] = []
            done: Future = Future()  # type: ignore[no-untyped-call]
            until = [0]

            def on_pong(_d: bytes) -> None:
                now = time.perf_counter_ns()
                times.append(now)
                if now >= until[0]:
                    done.set_result(True)  # type: ignore[no-untyped-call]
                else:
                    pub.publish(msg)
            node.create_subscription(type(msg), PONG, on_pong, _sub_qos(), raw=True)
            ex.add_node(node)
            deadline = time.monotonic() + MATCH_TIMEOUT_S
            while not (pub.get_subscription_count() and node.count_publishers(PONG)):
                if time.monotonic() > deadline:
                    raise TimeoutError('bench_echo did not match in '
                                       f'{MATCH_TIMEOUT_S:g} s')
                ex.spin_once(timeout_sec=0.05)
            # the echo's publisher must see us too: a first round trip proves it
            t_end = time.monotonic() + 2.0
            until[0] = time.perf_counter_ns()
            while not times and time.monotonic() < deadline:
                pub.publish(msg)
                ex.spin_once(timeout_sec=0.1)
            done = Future()  # type: ignore[no-untyped-call]
            times.clear()
            start = time.perf_counter_ns()
            until[0] = start + int(duration_s * 1e9)
            times.append(start)
            pub.publish(msg)
            t_end = time.monotonic() + duration_s + 5.0
            while not done.done() and time.monotonic() < t_end:  # type: ignore[no-untyped-call]
                ex.spin_until_future_complete(done, timeout_sec=0.1)
            rt = np.diff(np.array(times)) / 1e3
            hop, _n = hop_cost_us(ctx, 'events')
        finally:
            ex.remove_node(node)
            node.destroy_node()  # type: ignore[no-untyped-call]
            ex.shutdown()
            rclpy.try_shutdown(context=ctx)
            child.send_signal(2)
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.wait(10)
            if child.poll() is None:
                child.kill()
    if rt.size == 0:
        raise RuntimeError('no round trip completed')
    return {'rclpy_roundtrip_us': float(np.median(rt)),
            'rclpy_roundtrip_p99_us': float(np.percentile(rt, 99)),
            'roundtrips': int(rt.size), 'calibration_hop_us': hop}


# -- the bare chain ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Relay:
    """A node of the bare chain: ``fires_on`` topics each once per step -> ``outputs``.

    :param subscribes: every topic the rig's node subscribes (each delivered, most ignored).
    :param fires_on: the step's inputs it waits for (one message each per step).
    :param outputs: what it publishes when they are in.
    :param first_on_clock: also publish step 0 on the first /clock (slave_sim: state 0).
    """

    name: str
    subscribes: tuple[tp.Topic, ...]
    fires_on: tuple[tp.Topic, ...]
    outputs: tuple[tp.Topic, ...]
    first_on_clock: bool = False


RELAYS = (
    Relay('human_force', (tp.CLOCK,), (tp.CLOCK,), (tp.HUMAN_FORCE,)),
    Relay('master_sim', (tp.CLOCK, tp.HUMAN_FORCE), (tp.HUMAN_FORCE,),
          (tp.MASTER_ACCEL, tp.MASTER_STATE)),
    Relay('slave_sim', (tp.CLOCK, tp.SLAVE_COMMAND), (tp.SLAVE_COMMAND,),
          (tp.SLAVE_STATE, tp.DISTURBANCE), first_on_clock=True),
    # the rig's ndob publishes both estimates every step, the feedback one first
    # (nodes/ndob.py: the TTC's last, as it closes the step)
    Relay('ndob', (tp.CLOCK, tp.SLAVE_STATE), (tp.SLAVE_STATE,),
          (tp.FEEDBACK_ESTIMATE, tp.DISTURBANCE_ESTIMATE)),
    Relay('ttc', (tp.CLOCK, tp.MASTER_ACCEL, tp.MASTER_STATE, tp.SLAVE_STATE,
                  tp.DISTURBANCE_ESTIMATE),
          (tp.MASTER_ACCEL, tp.MASTER_STATE, tp.SLAVE_STATE, tp.DISTURBANCE_ESTIMATE),
          (tp.SLAVE_COMMAND,)),
)


def _relay_node(spec: Relay, context: Any) -> Any:
    from rclpy.node import Node

    from ..nodes.qos import pub_qos

    node = Node(spec.name, context=context, start_parameter_services=False)
    pubs = [(node.create_publisher(_msg_class(t.type_name), t.name, pub_qos(t)),
             _sample(t.type_name)) for t in spec.outputs]
    counts = dict.fromkeys((t.name for t in spec.fires_on), 0)
    state = {'sent': 0, 'clock': 0}

    def fire() -> None:
        for p, m in pubs:
            p.publish(m)
        state['sent'] += 1

    def on(topic: str) -> Any:
        def cb(_d: bytes) -> None:
            if topic == tp.CLOCK.name:
                state['clock'] += 1
                if spec.first_on_clock and state['clock'] == 1:
                    fire()
            if topic in counts:
                counts[topic] += 1
                if min(counts.values()) > state['sent'] - (1 if spec.first_on_clock else 0):
                    fire()
        return cb
    for t in spec.subscribes:
        node.create_subscription(_msg_class(t.type_name), t.name, on(t.name), _sub_qos(),
                                 raw=True)
    return node


def _relay_main(names: Sequence[str], domain_id: int) -> int:
    """Child: the relays ``names`` in one process, one EventsExecutor, until SIGINT."""
    return host_until_stopped(
        lambda ctx: [_relay_node(next(r for r in RELAYS if r.name == n), ctx) for n in names],
        domain_id)


def _chain_cpu_s(children: Sequence[subprocess.Popen[bytes]]) -> float:
    """CPU time (s) so far of this process and of every child process (all threads)."""
    from ..graph.processes import own_cpu_s, pid_cpu_s

    return own_cpu_s() + sum(pid_cpu_s(c.pid) or 0.0 for c in children)


def measure_bare_chain(layout: str, steps: int, *, recorder: bool = False,
                       sched: str = 'normal', cpu: dict[str, float] | None = None) -> float:
    """Steps/s of the bare chain in ``layout`` (:mod:`teleop_ndob_ros.graph.layout`): the
    coordinator's /clock -> ... -> command -> next /clock, ``steps`` times, every process on
    the scheduling ``sched`` (``common.lockstep_sched``, whose default the rig's runs in the
    bench have: :func:`teleop_ndob_ros.nodes.rt.batch_scheduling`).

    :param recorder: also a bare recorder beside the coordinator, as the rig's recorder is
        in the runner: a subscription to /clock and every relay's output with the
        recorder's deep, reliable QoS that only counts, so each message is delivered to one
        more reader in one more process, as in the rig; without it, no recorder.
    :param cpu: if given, gets ``cpu_s`` (the CPU time of every process of the chain over
        the ``wall_s`` of the timed steps; /proc's clock ticks, 10 ms on Linux),
        ``cpu_us_per_step`` and ``cores_used`` (over wall time)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.task import Future

    from ..domains import leased_domain
    from ..graph.layout import process_groups
    from ..nodes.qos import pub_qos
    from ..nodes.rt import batch_scheduling

    names = [r.name for r in RELAYS]
    with batch_scheduling(sched), leased_domain() as did:
        groups = process_groups(layout, names)
        children = [subprocess.Popen([sys.executable, '-m', __name__, 'relay', str(did),
                                      ','.join(g.nodes)], env=_env(did),
                                     stdin=subprocess.DEVNULL) for g in groups]
        ctx = Context()
        rclpy.init(context=ctx, domain_id=did)
        ex = EventsExecutor(context=ctx)
        local = [] if groups else [_relay_node(r, ctx) for r in RELAYS]
        coord = Node('coordinator', context=ctx, start_parameter_services=False)
        clock = coord.create_publisher(_msg_class(tp.CLOCK_TYPE), tp.CLOCK.name,
                                       pub_qos(tp.CLOCK))
        tick = _sample(tp.CLOCK_TYPE)
        done: Future = Future()  # type: ignore[no-untyped-call]
        n = {'cmd': 0, 't_end': 0.0}

        def on_command(_d: bytes) -> None:
            n['cmd'] += 1
            if n['cmd'] >= steps:
                n['t_end'] = time.perf_counter()
                done.set_result(True)  # type: ignore[no-untyped-call]
            else:
                clock.publish(tick)
        cmd_sub = coord.create_subscription(_msg_class(tp.FLOAT64_ARRAY), tp.SLAVE_COMMAND.name,
                                            on_command, _sub_qos(), raw=True)
        recorded = [tp.CLOCK, *dict.fromkeys(t for r in RELAYS for t in r.outputs)]
        if recorder:
            from ..nodes.coordinator import _counting_qos

            taken = {'n': 0}

            def on_any(_d: bytes) -> None:
                taken['n'] += 1
            rec = Node('recorder', context=ctx, start_parameter_services=False)
            rec_subs = [rec.create_subscription(_msg_class(t.type_name), t.name, on_any,
                                                _counting_qos(t), raw=True) for t in recorded]
            local.append(rec)
        for node in (*local, coord):
            ex.add_node(node)
        try:
            want_subs = {t.name: sum(t in r.subscribes for r in RELAYS)
                         for r in RELAYS for t in r.outputs}
            want_subs[tp.CLOCK.name] = sum(tp.CLOCK in r.subscribes for r in RELAYS)
            if recorder:
                for t in recorded:
                    want_subs[t.name] += 1
            deadline = time.monotonic() + MATCH_TIMEOUT_S
            while True:
                ok = (clock.get_subscription_count() >= want_subs[tp.CLOCK.name]
                      and cmd_sub.get_publisher_count() >= 1
                      and all(coord.count_subscribers(t) >= k for t, k in want_subs.items())
                      and all(coord.count_publishers(t.name) >= 1
                              for r in RELAYS for t in r.outputs)
                      and (not recorder or all(sub.get_publisher_count() >= 1
                                               for sub in rec_subs)))
                if ok:
                    break
                if time.monotonic() > deadline:
                    raise TimeoutError(f'bare chain ({layout}): graph not matched in '
                                       f'{MATCH_TIMEOUT_S:g} s')
                if any(c.poll() is not None for c in children):
                    raise RuntimeError(f'bare chain ({layout}): a relay process exited')
                ex.spin_once(timeout_sec=0.05)
            # the relays' own publishers match on their side a moment later: settle
            t_settle = time.monotonic() + 1.0
            while time.monotonic() < t_settle:
                ex.spin_once(timeout_sec=0.05)
            cpu0 = _chain_cpu_s(children)
            t0 = time.perf_counter()
            clock.publish(tick)
            t_stop = time.monotonic() + max(60.0, steps / 20.0)
            while not done.done() and time.monotonic() < t_stop:  # type: ignore[no-untyped-call]
                ex.spin_until_future_complete(done, timeout_sec=0.1)
            if not done.done():  # type: ignore[no-untyped-call]
                raise TimeoutError(f'bare chain ({layout}): stalled at step {n["cmd"]}')
            wall = n['t_end'] - t0
            if cpu is not None:
                used = _chain_cpu_s(children) - cpu0
                cpu.update(cpu_us_per_step=used / steps * 1e6, cores_used=used / wall,
                           cpu_s=used, wall_s=wall)
            return steps / wall
        finally:
            stop_graph(ex, ctx, (*local, coord), children, signal.SIGINT)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='python -m teleop_ndob_ros.bench.baselines')
    sub = ap.add_subparsers(dest='cmd', required=True)
    e = sub.add_parser('echo')
    e.add_argument('domain', type=int)
    r = sub.add_parser('relay')
    r.add_argument('domain', type=int)
    r.add_argument('nodes')
    a = ap.parse_args(argv)
    if a.cmd == 'echo':
        return _echo(a.domain)
    return _relay_main(a.nodes.split(','), a.domain)


if __name__ == '__main__':
    sys.exit(main())
