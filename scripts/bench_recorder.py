#!/usr/bin/env python3
"""Sustained recorder throughput: how many msg/s the RecorderNode records with no drop.

A publisher process sends serialized messages on 8 topics (the graph's shapes: JointState
and Float64MultiArray) at a fixed total rate; the RecorderNode in this process records them.
The publisher runs with the ``replay`` command's Fast DDS profile (a 10 ms writer heartbeat,
:func:`teleop_ndob_ros.graph.replay.fast_heartbeat_profile`), as a player of messages: with
Fast DDS's default 3 s heartbeat, a sample the shared-memory transport dropped is repaired
only after its writer's history (1000 per topic, 0.15 s at 55k msg/s) has moved on, so a
subscriber that only counts lost 22-341 messages at 55-72k msg/s, and the figure measured
the repair timing, not the subscriber; with the profile, none (docs/performance.md).
For each rate it prints what was published, received, recorded and lost (publication
sequence gaps), and the rate actually achieved. Not a test: it prints figures.

    python scripts/bench_recorder.py [--rates 10000 20000 40000] [--seconds 3]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TOPICS = [f'bench/js{i}' for i in range(4)] + [f'bench/fa{i}' for i in range(4)]


def publisher(domain: int, rate: float, seconds: float) -> int:
    from teleop_ndob_ros.graph.replay import fast_heartbeat_profile

    with fast_heartbeat_profile():
        return _publish(domain, rate, seconds)


def _publish(domain: int, rate: float, seconds: float) -> int:
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('bench_publisher', context=ctx)
    pubs = []
    payloads = []
    for name in TOPICS:
        if '/js' in name:
            pubs.append(node.create_publisher(JointState, name, QoSProfile(depth=1000)))
            payloads.append(serialize_message(JointState(
                name=['shoulder', 'elbow'], position=[0.1, 0.2], velocity=[0.3, 0.4],
                effort=[0.5, 0.6])))
        else:
            pubs.append(node.create_publisher(Float64MultiArray, name, QoSProfile(depth=1000)))
            payloads.append(serialize_message(Float64MultiArray(data=[1.0, 2.0])))
    deadline = time.monotonic() + 30
    while any(p.get_subscription_count() < 1 for p in pubs):
        if time.monotonic() > deadline:
            print('publisher: no recorder matched', file=sys.stderr)
            return 1
        time.sleep(0.01)
    n = int(rate * seconds)
    t0 = time.perf_counter()
    for k in range(n):
        pubs[k % len(pubs)].publish(payloads[k % len(pubs)])
        if k % 50 == 0:
            ahead = t0 + k / rate - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)  # pacing the publisher, not waiting for a result
    dt = time.perf_counter() - t0
    print(f'{n} {dt:.6f}', flush=True)
    # Stay matched until the recorder has taken everything (it closes stdin when done).
    sys.stdin.read()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return 0


def run_rate(rate: float, seconds: float) -> dict[str, float]:
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    from teleop_ndob_ros.bag import BagReader
    from teleop_ndob_ros.domains import leased_domain
    from teleop_ndob_ros.nodes.recorder import RecordedTopic, RecorderConfig, RecorderNode

    topics = tuple(RecordedTopic(t, 'sensor_msgs/msg/JointState' if '/js' in t else
                                 'std_msgs/msg/Float64MultiArray', pub_depth=1000)
                   for t in TOPICS)
    with leased_domain() as domain, tempfile.TemporaryDirectory() as tmp:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain)
        rec = RecorderNode(RecorderConfig(out_dir=str(Path(tmp) / 'bag'), topics=topics,
                                          queue_depth=10000), context=ctx)
        ex = EventsExecutor(context=ctx)
        ex.add_node(rec)
        env = dict(os.environ)
        pub = subprocess.Popen([sys.executable, __file__, '--publisher', str(domain),
                                str(rate), str(seconds)], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True, env=env)
        assert pub.stdout is not None and pub.stdin is not None
        cpu0 = time.process_time()  # the recorder's two threads and this spin loop
        line = pub.stdout.readline().split()
        published, pub_s = int(line[0]), float(line[1])
        deadline = time.monotonic() + 10 + seconds
        while sum(c.recorded for c in rec.counters().values()) < published and \
                time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        cpu_s = time.process_time() - cpu0
        counts = rec.counters()
        ex.remove_node(rec)
        rec.destroy_node()
        pub.stdin.close()
        pub.wait(timeout=30)
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)
        with BagReader(Path(tmp) / 'bag') as r:
            in_bag = r.message_count
            first, last = r.start_ns, r.end_ns
    received = sum(c.received for c in counts.values())
    return {
        'published': published,
        'publish_rate': published / pub_s,
        'received': received,
        'recorded': sum(c.recorded for c in counts.values()),
        'in_bag': in_bag,
        'lost': sum(c.lost for c in counts.values()),
        'recorded_rate': in_bag / max(1e-9, (last - first) * 1e-9),
        'cpu_us_per_msg': cpu_s / max(1, received) * 1e6,
    }


def run_bare(rate: float, seconds: float) -> dict[str, float]:
    """The same publisher, received by a bare subscriber in this process: the recorder's
    own take path (rcl subscriptions with the recorder's QoS, KEEP_LAST 10000 reliable, one
    wait set, ``take_message`` raw with its MessageInfo) that only counts, no queue and no
    bag. The middleware's ceiling for any rclpy recorder (``recorder_vs_bare_subscriber``)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from teleop_ndob_ros.domains import leased_domain

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE).get_c_qos_profile()
    with leased_domain() as domain:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain)
        node = rclpy.create_node('bare_subscriber', context=ctx)
        handles = []
        for name in TOPICS:
            cls = JointState if '/js' in name else Float64MultiArray
            cls.__class__.__import_type_support__()  # type: ignore[attr-defined]
            with node.handle:
                handles.append((_rclpy.Subscription(node.handle, cls, node.resolve_topic_name(
                    name), qos), cls))
        wait_set = _rclpy.WaitSet(len(handles), 0, 0, 0, 0, 0, ctx.handle)
        pub = subprocess.Popen([sys.executable, __file__, '--publisher', str(domain),
                                str(rate), str(seconds)], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
        assert pub.stdout is not None and pub.stdin is not None
        received = 0
        first_ns = last_ns = 0
        seqs = [[0, 0, 0] for _ in handles]  # min, max, count per topic
        published = -1
        pub_s = 0.0
        deadline = time.monotonic() + 40 + seconds
        cpu0 = time.process_time()
        import selectors

        sel = selectors.DefaultSelector()
        sel.register(pub.stdout, selectors.EVENT_READ)
        while (published < 0 or received < published) and time.monotonic() < deadline:
            if published < 0 and sel.select(timeout=0):
                line = pub.stdout.readline().split()
                published, pub_s = int(line[0]), float(line[1])
            wait_set.clear_entities()
            for h, _cls in handles:
                wait_set.add_subscription(h)
            wait_set.wait(50_000_000)
            for i, (h, cls) in enumerate(handles):
                take = h.take_message
                s = seqs[i]
                while True:
                    got = take(cls, True)
                    if got is None:
                        break
                    info = got[1]
                    recv, seq = info['received_timestamp'], info['publication_sequence_number']
                    if not first_ns:
                        first_ns = recv
                    last_ns = recv
                    received += 1
                    s[2] += 1
                    if s[0] == 0 or seq < s[0]:
                        s[0] = seq
                    s[1] = max(s[1], seq)
        cpu_s = time.process_time() - cpu0
        sel.close()
        for h, _cls in handles:
            h.destroy_when_not_in_use()
        node.destroy_node()
        pub.stdin.close()
        pub.wait(timeout=30)
        rclpy.try_shutdown(context=ctx)
    lost = sum(max(0, mx - mn + 1 - n) for mn, mx, n in seqs if mx)
    return {
        'published': published,
        'publish_rate': published / pub_s if pub_s else 0.0,
        'received': received,
        'lost': lost,
        'received_rate': received / max(1e-9, (last_ns - first_ns) * 1e-9),
        'cpu_us_per_msg': cpu_s / max(1, received) * 1e6,
    }


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == '--publisher':
        return publisher(int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]))
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rates', type=float, nargs='+', default=[10000, 20000, 30000, 40000],
                        help='total publish rates to try, msg/s')
    parser.add_argument('--seconds', type=float, default=3.0, help='publishing time per rate')
    args = parser.parse_args()
    print(f'{"target":>8} {"published":>9} {"pub msg/s":>9} {"received":>8} {"recorded":>8} '
          f'{"in bag":>8} {"lost":>6} {"rec msg/s":>9}')
    best = 0.0
    for rate in args.rates:
        r = run_rate(rate, args.seconds)
        ok = r['lost'] == 0 and r['in_bag'] == r['published']
        if ok:
            best = max(best, r['recorded_rate'])
        print(f'{rate:8.0f} {r["published"]:9.0f} {r["publish_rate"]:9.0f} {r["received"]:8.0f} '
              f'{r["recorded"]:8.0f} {r["in_bag"]:8.0f} {r["lost"]:6.0f} '
              f'{r["recorded_rate"]:9.0f}{"" if ok else "  DROPS"}', flush=True)
    print(f'highest sustained rate with no drop: {best:,.0f} msg/s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
