"""Synthesized bags for the analysis tests: each topic from its own stamps and values, with
the run record of a given rig, so a test knows every sample the metrics see."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from teleop_ndob_ros import topics
from teleop_ndob_ros.analysis.record import run_record
from teleop_ndob_ros.bag import BagReader, BagWriter
from teleop_ndob_ros.bag.codec import MessageFactory

TS = get_typestore(Stores.ROS2_JAZZY)


@dataclass
class Stream:
    """One JointState topic: stamps (ns), a field's values (N, 2), log times (ns; default
    the stamps)."""

    stamps: np.ndarray
    values: np.ndarray
    log_ns: np.ndarray | None = None
    field_name: str = 'position'

    def log(self) -> np.ndarray:
        return self.stamps if self.log_ns is None else self.log_ns


@dataclass
class Event:
    """A ParameterEvent: ``node`` set ``values`` (name -> flat list), received at ``log_ns``;
    ``new`` marks a declaration (``new_parameters``)."""

    log_ns: int
    node: str
    values: dict[str, list[float]]
    new: bool = False


@dataclass
class SynthBag:
    master: Stream
    slave: Stream
    estimate: Stream
    disturbance: Stream | None = None
    commands: tuple[np.ndarray, np.ndarray] | None = None  # log times, (N, 2) values
    events: list[Event] = field(default_factory=list)
    #: write the disturbance topic without messages (what the recorder leaves for an
    #: external slave) when ``disturbance`` is None
    empty_disturbance: bool = True


def parameter_event(ev: Event) -> bytes:
    t = TS.types
    Value = t['rcl_interfaces/msg/ParameterValue']
    Param = t['rcl_interfaces/msg/Parameter']
    e8, e0 = np.zeros(0, dtype=np.uint8), np.zeros(0, dtype=bool)

    def value(v: Sequence[float]) -> Any:
        return Value(type=8, bool_value=False, integer_value=0, double_value=0.0,
                     string_value='', byte_array_value=e8, bool_array_value=e0,
                     integer_array_value=np.zeros(0, dtype=np.int64),
                     double_array_value=np.asarray(v, dtype=float), string_array_value=[])
    params = [Param(name=k, value=value(v)) for k, v in ev.values.items()]
    msg = t['rcl_interfaces/msg/ParameterEvent'](
        stamp=t['builtin_interfaces/msg/Time'](sec=ev.log_ns // 10**9,
                                               nanosec=ev.log_ns % 10**9),
        node=ev.node, new_parameters=params if ev.new else [],
        changed_parameters=[] if ev.new else params, deleted_parameters=[])
    return bytes(TS.serialize_cdr(msg, 'rcl_interfaces/msg/ParameterEvent'))


def write_bag(path: Path, rig: Any, bag: SynthBag) -> Path:
    """Write ``bag`` (joints of ``rig``) with ``rig``'s run record; returns the path."""
    m = MessageFactory()
    c = rig.common
    rows: list[tuple[int, str, bytes]] = []

    def add(topic: str, names: list[str], s: Stream) -> None:
        for ns, v, log in zip(s.stamps.tolist(), s.values, s.log().tolist()):
            kw = {'position': None, 'velocity': None, 'effort': None, s.field_name: v}
            rows.append((int(log), topic, m.joint_state(int(ns), names, **kw)))

    add(topics.MASTER_STATE.name, list(c.master_joints), bag.master)
    add(topics.SLAVE_STATE.name, list(c.joints), bag.slave)
    add(topics.DISTURBANCE_ESTIMATE.name, list(c.joints), bag.estimate)
    if bag.disturbance is not None:
        add(topics.DISTURBANCE.name, list(c.joints), bag.disturbance)
    if bag.commands is not None:
        for log, v in zip(bag.commands[0].tolist(), bag.commands[1]):
            rows.append((int(log), topics.SLAVE_COMMAND.name, m.float64_array(v)))
    for ev in bag.events:
        rows.append((ev.log_ns, topics.PARAMETER_EVENTS.name, parameter_event(ev)))
    rows.sort(key=lambda r: r[0])
    with BagWriter(path) as w:
        names = [topics.MASTER_STATE, topics.SLAVE_STATE, topics.DISTURBANCE_ESTIMATE]
        if bag.disturbance is not None or bag.empty_disturbance:
            names.append(topics.DISTURBANCE)
        if bag.commands is not None:
            names.append(topics.SLAVE_COMMAND)
        if bag.events:
            names.append(topics.PARAMETER_EVENTS)
        for t in names:
            w.add_topic('/' + t.name.lstrip('/'), t.type_name)
        w.add_run_record(run_record(rig, scenario='synth', argv=['test'], timing='realtime',
                                    mode='graph', delay_steps=0, source='test'))
        for log, topic, data in rows:
            w.write('/' + topic.lstrip('/'), data, log, log)
    return path


def chunk_order_errors(bag: Path) -> list[str]:
    """Where a message's log time is earlier than the one before it in the same chunk, read
    with mcap's own reader: what ``mcap doctor --strict-message-order`` reports. (The Go
    ``mcap`` CLI is not installable here: no Go toolchain, and it is on no Python or Debian
    package registry, so the check is written with the library.)"""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk

    errors = []
    for path in sorted(Path(bag).glob('*.mcap')):
        with path.open('rb') as f:
            chunks = [r for r in StreamReader(f, emit_chunks=True).records
                      if isinstance(r, Chunk)]
        for i, chunk in enumerate(chunks):
            last = -1
            for rec in breakup_chunk(chunk, validate_crc=True):
                t = getattr(rec, 'log_time', None)
                if t is None:
                    continue
                if t < last:
                    errors.append(f'{path.name} chunk {i}: log time {t} after {last}')
                last = t
    return errors


def copy_topics(src_bag: Path, out: Path, keep: Sequence[str], *,
                declare: Sequence[str] | None = None,
                custom_data: dict[str, str] | None = None) -> Path:
    """A copy of ``src_bag`` with only the messages of ``keep`` and its run record; the
    topics ``declare`` (default ``keep``) are declared, so a topic may be kept without
    messages (what the recorder writes for a topic nobody published)."""
    with BagReader(src_bag) as src, BagWriter(out, custom_data=custom_data) as dst:
        for name in keep if declare is None else declare:
            dst.add_topic(name, src.topics[name].type_name)
        for m in src.messages(list(keep)):
            dst.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
        record = src.run_record()
        assert record is not None
        dst.add_run_record(record)
    return out


#: the rig's message tags (nodes/auth.py): keyed by a per-run key, so they differ per run.
_TAG = re.compile(rb'(tg1:(?:[0-9]{20}:)?)[0-9a-f]{32}')


def tagless_payloads(bag: Path, topic_names: Sequence[str]) -> dict[str, list[bytes]]:
    """Every message's bytes on ``topic_names``, per topic, with the tag's digest zeroed
    (its stamp kept): two runs' data compared byte for byte."""
    with BagReader(bag) as r:
        out: dict[str, list[bytes]] = {}
        for m in r.messages(list(topic_names)):
            out.setdefault(m.topic, []).append(_TAG.sub(lambda g: g[1] + b'0' * 32, m.data))
        return out
