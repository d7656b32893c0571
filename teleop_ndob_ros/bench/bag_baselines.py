"""BENCHMARK BASELINES ONLY, for bags: the bare ``mcap`` writer on the recorder benchmark's
messages (``recorder_vs_raw_mcap``) and rosbags' ``AnyReader`` deserialising every message of
a bag (``metrics_vs_anyreader``)."""

from __future__ import annotations

import time
from pathlib import Path

from .. import topics as tp

#: the bag writer's default chunk size (teleop_ndob_ros/bag/writer.py)
CHUNK_SIZE = 256 * 1024


def recorder_messages(n: int) -> list[tuple[str, str, bytes]]:
    """``(topic, type, CDR bytes)`` of the recorder benchmark (scripts/bench_recorder.py):
    8 topics, JointState and Float64MultiArray, round-robin."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    js = serialize_message(JointState(name=['shoulder', 'elbow'], position=[0.1, 0.2],
                                      velocity=[0.3, 0.4], effort=[0.5, 0.6]))
    fa = serialize_message(Float64MultiArray(data=[1.0, 2.0]))
    kinds = [(f'/bench/js{i}', tp.JOINT_STATE, js) for i in range(4)] + [
        (f'/bench/fa{i}', tp.FLOAT64_ARRAY, fa) for i in range(4)]
    return [kinds[k % len(kinds)] for k in range(n)]


def measure_raw_mcap(n: int, directory: Path) -> tuple[float, float]:
    """``(msg/s, CPU us per message)`` of the bare ``mcap`` writer (ros2 profile, the bag
    writer's default chunk size and compression, zstd) writing ``n`` messages of
    :func:`recorder_messages`."""
    from mcap.writer import CompressionType, Writer

    msgs = recorder_messages(n)
    path = directory / 'raw.mcap'
    with path.open('wb') as f:
        t0, c0 = time.perf_counter(), time.process_time()
        w = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        w.start(profile='ros2', library='bench')
        schema = {ty: w.register_schema(ty, 'ros2msg', b'') for ty in
                  (tp.JOINT_STATE, tp.FLOAT64_ARRAY)}
        chans: dict[str, int] = {}
        for i, (topic, ty, data) in enumerate(msgs):
            ch = chans.get(topic)
            if ch is None:
                ch = chans[topic] = w.register_channel(topic, 'cdr', schema[ty])
            w.add_message(ch, log_time=i, data=data, publish_time=i, sequence=i)
        w.finish()  # type: ignore[no-untyped-call]
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    return n / elapsed, cpu / n * 1e6


def measure_anyreader(bag: Path) -> tuple[float, int, float]:
    """``(seconds, messages, CPU seconds)`` rosbags' ``AnyReader`` takes to deserialise every
    message."""
    from rosbags.highlevel import AnyReader

    t0, c0 = time.perf_counter(), time.process_time()
    n = 0
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages(connections=reader.connections):
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return time.perf_counter() - t0, n, time.process_time() - c0
