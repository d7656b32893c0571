"""Benchmark: write and read back a bag shaped like a 1 kHz rig run.

``python -m teleop_ndob_ros.bag.bench [--seconds 60] [--rate 1000]`` writes the graph's
topics (JointState x4, Float64MultiArray x3, Clock) at ``rate`` for ``seconds`` of log time
into a temporary bag, then times opening it, the columnar readers on every topic, and a
full raw iteration. Prints figures; it is not a test.
"""

from __future__ import annotations

import struct
import tempfile
import time
from pathlib import Path

import numpy as np

from .reader import BagReader
from .writer import BagWriter

_JOINT_TOPICS = ('/master/joint_states', '/slave/joint_states', '/slave/disturbance',
                 '/ndob/disturbance_estimate')
_ARRAY_TOPICS = ('/human/force', '/master/joint_accelerations',
                 '/slave/effort_controller/commands')


def _joint_state_template(names: tuple[str, ...]) -> tuple[bytes, list[int]]:
    """CDR JointState with n joints; returns bytes and offsets of the 3n floats."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    js = ts.types['sensor_msgs/msg/JointState']
    hdr = ts.types['std_msgs/msg/Header']
    tm = ts.types['builtin_interfaces/msg/Time']
    n = len(names)
    marker = np.arange(1, 3 * n + 1, dtype=np.float64) * 1.2345e-7
    msg = js(header=hdr(stamp=tm(sec=0, nanosec=0), frame_id=''), name=list(names),
             position=marker[:n], velocity=marker[n:2 * n], effort=marker[2 * n:])
    data = bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
    offs = [data.index(struct.pack('<d', v)) for v in marker]
    return data, offs


def _array_template(m: int) -> tuple[bytes, int]:
    data = struct.pack('<4sII', b'\x00\x01\x00\x00', 0, 0) + struct.pack('<I', m)
    pad = (-(len(data) - 4)) % 8
    data += b'\x00' * pad
    off = len(data)
    return data + b'\x00' * (8 * m), off


def write_bench_bag(path: Path, *, seconds: float, rate_hz: float) -> int:
    """Write the benchmark bag; returns the message count."""
    n_steps = int(seconds * rate_hz)
    dt_ns = int(1e9 / rate_hz)
    js_data, js_offs = _joint_state_template(('shoulder', 'elbow'))
    arr_data, arr_off = _array_template(2)
    clock = bytearray(struct.pack('<4siI', b'\x00\x01\x00\x00', 0, 0))
    count = 0
    with BagWriter(path, overwrite=True) as w:
        ids_js = [w.add_topic(t, 'sensor_msgs/msg/JointState') for t in _JOINT_TOPICS]
        ids_arr = [w.add_topic(t, 'std_msgs/msg/Float64MultiArray') for t in _ARRAY_TOPICS]
        id_clock = w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        js = bytearray(js_data)
        arr = bytearray(arr_data)
        for k in range(n_steps):
            t = k * dt_ns
            sec, nsec = divmod(t, 1_000_000_000)
            struct.pack_into('<iI', clock, 4, sec, nsec)
            w.write(id_clock, bytes(clock), t, t)
            struct.pack_into('<iI', js, 4, sec, nsec)
            for j, off in enumerate(js_offs):
                struct.pack_into('<d', js, off, np.sin(1e-3 * k + j))
            for cid in ids_js:
                w.write(cid, bytes(js), t, t)
            struct.pack_into('<dd', arr, arr_off, 0.5 * k, -0.5 * k)
            for cid in ids_arr:
                w.write(cid, bytes(arr), t, t)
            count += 1 + len(ids_js) + len(ids_arr)
    return count


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the figures."""
    from .. import argtypes as at

    parser = at.OneLineParser(description=__doc__)
    parser.add_argument('--seconds', type=at.finite_float(0.0, 3600.0, lo_open=True, unit='s'),
                        default=60.0, help='log time, s')
    parser.add_argument('--rate', type=at.finite_float(1.0, 20_000.0, unit='Hz'),
                        default=1000.0, help='rate per topic, Hz')
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'bench'
        t0 = time.perf_counter()
        count = write_bench_bag(path, seconds=args.seconds, rate_hz=args.rate)
        t_write = time.perf_counter() - t0
        size = (path / 'bench_0.mcap').stat().st_size
        print(f'wrote {count} messages ({size / 2**20:.1f} MiB) in {t_write:.2f} s '
              f'= {count / t_write:,.0f} msg/s')
        t0 = time.perf_counter()
        with BagReader(path) as r:
            t_open = time.perf_counter() - t0
            t1 = time.perf_counter()
            n_rows = 0
            for name in _JOINT_TOPICS:
                n_rows += len(r.joint_states(name).t_ns)
            for name in _ARRAY_TOPICS:
                n_rows += len(r.float64_arrays(name).t_ns)
            t_cols = time.perf_counter() - t1
            t1 = time.perf_counter()
            n_raw = sum(1 for _ in r.messages())
            t_iter = time.perf_counter() - t1
        print(f'open + topic stats: {t_open:.3f} s')
        print(f'columnar read of {len(_JOINT_TOPICS) + len(_ARRAY_TOPICS)} topics '
              f'({n_rows} rows): {t_cols:.3f} s; open + columns: {t_open + t_cols:.3f} s')
        print(f'raw iteration of all {n_raw} messages: {t_iter:.2f} s')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
