"""Write an offline :class:`~teleop_ndob_ros.core.simulation.SimResult` as the bag the
lockstep graph records (``teleop-ndob simulate --record DIR``).

The bag has the graph's topics (:data:`teleop_ndob_ros.topics.GRAPH_TOPICS`, absolute names
in the root namespace), their types and offered QoS, and one message per topic per sample.
Sample ``k`` is stamped with sim time ``start_time_s + k period`` (integer ns, see
:func:`sample_stamp_ns`); ``log_time = publish_time = stamp``, as a lockstep recorder on
``/clock`` writes them. Messages are serialized with rosbags' Jazzy typestore (no rclpy).

What each topic carries for sample ``k`` (the content strings of :mod:`teleop_ndob_ros.topics`):

* ``/clock``: the stamp;
* ``human/force``: ``F_H,k`` (N);
* ``master/joint_accelerations``: ``q̈_m,k`` (rad/s²), written before ``master/joint_states``;
* ``master/joint_states``: ``q_m,k``, ``q̇_m,k``, effort ``Jᵀ(q_m,k) F_H,k`` (N m);
* ``slave/joint_states``: ``q_k``, ``q̇_k``, effort = the torque applied over the last
  period, ``τ_applied,k-1`` (0 at ``k = 0``);
* ``slave/disturbance``: ``d(t_k)`` (N m) in effort;
* ``ndob/feedback_estimate``: the estimate the master is sent (N m) in effort, and with
  ``ndob.observer: both`` ``ndob/estimates/{ndob,momentum}``, each observer's own;
* ``ndob/disturbance_estimate``: ``d̂_k`` (N m) in effort;
* ``slave/effort_controller/commands``: ``τ_k`` (N m);
* ``diagnostics``: one status per second of sim time (the offline run has no timing to report).

The run record (MCAP metadata ``teleop_ndob_ros.run``) holds ``params_yaml`` (the resolved
parameters as a ROS 2 params file, :func:`teleop_ndob_ros.config.node_params_yaml`),
``command_line``, ``package_version``, ``scenario``, ``timing`` (``offline``), ``mode``
(``discrete``/``continuous``), ``delay_steps`` and ``source``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import topics as tp
from ..bag.bulk import sampled_block
from ..bag.codec import CdrTemplate, MessageFactory
from ..bag.qos import QosProfileSpec
from ..bag.writer import CLOCK_KEY, BagWriter
from ..core.grid import SampleGrid
from ..core.plant import joint_torque_from_tip_force
from ..core.simulation import SimResult
from ..params import RigParams
from ..run_record import params_yaml_text, run_record  # noqa: F401  (their old home)
from ..scenario import rig_models
from .bilateral import felt_estimate

#: Run record keys this module writes and :mod:`.metrics` reads.
PARAMS_YAML_KEY = 'params_yaml'
RUN_RECORD_KEYS = ('params_yaml', 'command_line', 'package_version', 'scenario', 'timing',
                   'mode', 'delay_steps', 'source')


def sample_grid(rig: RigParams) -> SampleGrid:
    """The run's sample grid: sample 0 at ``rig.common.start_time_s``, the period of
    ``rig.common.rate_hz`` (rounded to ns), ``duration_s`` of samples."""
    c = rig.common
    return SampleGrid.of(c.rate_hz, c.duration_s, c.start_time_s)


def start_ns(rig: RigParams) -> int:
    """Stamp of sample 0, ns: ``rig.common.start_time_s`` in integer nanoseconds."""
    return sample_grid(rig).start_ns


def sample_stamp_ns(rig: RigParams, k: int | np.ndarray) -> Any:
    """ROS stamp of sample ``k``: ``start_ns + k period_ns`` (int ns; ``k`` may be an array)."""
    return sample_grid(rig).stamps_of(k)


def qos_spec(topic: tp.Topic) -> QosProfileSpec:
    """The offered QoS of a graph topic as the bag stores it."""
    return QosProfileSpec(depth=topic.pub_depth,
                          reliability='reliable' if topic.reliable else 'best_effort')




def sample_messages(res: SimResult, rig: RigParams, *, fast: bool = True
                    ) -> list[tuple[tp.Topic, list[bytes]]]:
    """The CDR bytes of every per-sample message, topic by topic in the order a lockstep
    step publishes them (``/clock`` … ``slave/effort_controller/commands``).

    :param fast: serialize with :class:`CdrTemplate` (default) or message by message with
        :class:`MessageFactory` (the reference the fast path is tested against).
    """
    return [(topic, _as_bytes(rows)) for topic, rows in sample_payloads(res, rig, fast=fast)]


def sample_payloads(res: SimResult, rig: RigParams, *, fast: bool = True
                    ) -> list[tuple[tp.Topic, np.ndarray | list[bytes]]]:
    """:func:`sample_messages` with each topic's messages as one ``(N, L)`` uint8 array
    (row ``k`` the CDR bytes of sample ``k``) when ``fast``, else a list of bytes."""
    c = rig.common
    n = len(res.t)
    stamps = np.asarray(sample_stamp_ns(rig, np.arange(n)), dtype=np.int64)
    slave_names, master_names = list(c.joints), list(c.master_joints)
    # the master's own model: the analytic arm, or its URDF arm (n joints, its task axes)
    master_effort = joint_torque_from_tip_force(rig_models(rig)['master_sim'], res.q_m,
                                                res.force)
    slave_effort = np.zeros_like(res.q)
    slave_effort[1:] = res.tau_applied[:-1]  # the torque that acted over [t_k-1, t_k]
    m = MessageFactory()

    def js(names: list[str], fields: tuple[bool, bool, bool]) -> Any:
        def build(ns: int, arrays: list[np.ndarray]) -> bytes:
            it = iter(arrays)
            vals = [next(it) if f else None for f in fields]
            return m.joint_state(ns, names, *vals)
        return build

    def fa(ns: int, arrays: list[np.ndarray]) -> bytes:
        del ns
        return m.float64_array(arrays[0])

    def clock(ns: int, arrays: list[np.ndarray]) -> bytes:
        del arrays
        return m.clock(ns)

    full, effort_only = (True, True, True), (False, False, True)
    spec: list[tuple[tp.Topic, Any, bool, list[np.ndarray]]] = [
        (tp.CLOCK, clock, True, []),
        (tp.HUMAN_FORCE, fa, False, [res.force]),
        (tp.MASTER_ACCEL, fa, False, [res.qdd_m]),
        (tp.MASTER_STATE, js(master_names, full), True, [res.q_m, res.qd_m, master_effort]),
        (tp.SLAVE_STATE, js(slave_names, full), True, [res.q, res.qd, slave_effort]),
        (tp.DISTURBANCE, js(slave_names, effort_only), True, [res.d]),
        (tp.FEEDBACK_ESTIMATE, js(slave_names, effort_only), True, [felt_estimate(res)]),
        *[(tp.OBSERVER_ESTIMATES[name], js(slave_names, effort_only), True,
           [res.extras[f'd_hat_{name}']]) for name in tp.OBSERVER_ESTIMATES
          if rig.ndob.observer == 'both' and f'd_hat_{name}' in res.extras],
        (tp.DISTURBANCE_ESTIMATE, js(slave_names, effort_only), True, [res.d_hat]),
        (tp.SLAVE_COMMAND, fa, False, [res.tau]),
    ]
    out: list[tuple[tp.Topic, np.ndarray | list[bytes]]] = []
    for topic, build, stamped, arrays in spec:
        rows: np.ndarray | list[bytes]
        if fast:
            tmpl = CdrTemplate(build, [a.shape[1] for a in arrays], stamp=stamped)
            rows = tmpl.buffer(stamps if stamped else None, arrays) if arrays else \
                tmpl.buffer(stamps, [np.zeros((n, 0))])
        else:
            rows = [build(int(stamps[k]), [a[k] for a in arrays]) for k in range(n)]
        out.append((topic, rows))
    return out


def record_result(res: SimResult, rig: RigParams, out_dir: str | os.PathLike[str], *,
                  scenario: str, overwrite: bool = False,
                  argv: Sequence[str] | None = None, bulk: bool = True) -> Path:
    """Write ``res`` (run with ``rig``) as a rosbag2 MCAP bag directory ``out_dir``.

    Every topic's messages have one CDR layout (one size) for all samples, so the whole run
    goes to :meth:`BagWriter.write_records` as one block of Message records built with numpy
    (:func:`teleop_ndob_ros.bag.bulk.sampled_block`): the same file as writing message by
    message, 9-13x less CPU for the 60 s paper run (docs/bags.md, "Offline bags in bulk").
    Payloads whose sizes differ from sample to sample are written message by message.

    :param res: an offline result, one row per sample ``k = 0 … N``.
    :param rig: the resolved parameters the run used (stored in the run record).
    :param scenario: the scenario name, stored and shown by ``metrics``.
    :param overwrite: replace an existing bag directory.
    :param argv: the command line, stored in the run record.
    :param bulk: write through the bulk path (default); ``False`` hands every message to
        :meth:`BagWriter.write` (the reference the bulk path is tested against).
    :return: the bag directory.
    :raises BagExistsError: if ``out_dir`` exists and ``overwrite`` is false.
    :raises BagWriteError: if it cannot be written.
    """
    n_samples = len(res.t)
    stamps = np.asarray(sample_stamp_ns(rig, np.arange(n_samples)), dtype=np.int64)
    rate_steps = max(1, int(round(rig.common.rate_hz)))  # one diagnostics message per second
    per_sample = sample_payloads(res, rig)
    m = MessageFactory()
    with BagWriter(out_dir, overwrite=overwrite, custom_data={CLOCK_KEY: 'sim'}) as w:
        ids = {t.name: w.add_topic(_absolute(t.name), t.type_name, qos=qos_spec(t))
               for t in (*tp.GRAPH_TOPICS, *(t for t, _ in per_sample
                                             if t in tp.OBSERVER_TOPICS))}
        w.add_run_record(run_record(
            rig, scenario=scenario, argv=argv, timing='offline',
            mode=str(res.meta.get('mode', 'discrete')),
            delay_steps=int(res.meta.get('delay_steps', 0)),  # type: ignore[call-overload]
            source='teleop-ndob simulate --record'))
        diag = ids[tp.DIAGNOSTICS.name]
        diagnostics = [(k, diag, m.diagnostics(int(stamps[k]), k, float(res.t[k])))
                       for k in range(0, n_samples, rate_steps)]
        fixed = [(ids[t.name], fixed_rows(rows)) for t, rows in per_sample]
        if bulk and all(rows is not None for _, rows in fixed):
            w.write_records(sampled_block(
                stamps, stamps, np.arange(n_samples),
                [(cid, rows) for cid, rows in fixed if rows is not None], diagnostics))
        else:
            _write_per_message(w, stamps, [(ids[t.name], _as_bytes(rows))
                                           for t, rows in per_sample], diagnostics)
    return Path(out_dir).absolute()


def fixed_rows(rows: np.ndarray | list[bytes]) -> np.ndarray | None:
    """``rows`` as one ``(N, L)`` uint8 array if every message has the same size ``L``,
    else ``None``."""
    if isinstance(rows, np.ndarray):
        return rows if rows.ndim == 2 and rows.dtype == np.uint8 else None
    sizes = {len(r) for r in rows}
    if len(sizes) != 1:
        return None
    return np.frombuffer(b''.join(rows), dtype=np.uint8).reshape(len(rows), sizes.pop())


def _as_bytes(rows: np.ndarray | list[bytes]) -> list[bytes]:
    if isinstance(rows, list):
        return rows
    flat, length = rows.tobytes(), rows.shape[1]
    return [flat[i * length:(i + 1) * length] for i in range(len(rows))]


def _write_per_message(w: BagWriter, stamps: np.ndarray,
                       channels: list[tuple[int, list[bytes]]],
                       extras: list[tuple[int, int, bytes]]) -> None:
    """Sample by sample: each channel's message, then the extras of that sample."""
    ns_of = stamps.tolist()
    by_sample: dict[int, list[tuple[int, bytes]]] = {}
    for k, cid, data in extras:
        by_sample.setdefault(k, []).append((cid, data))
    write = w.write
    for k, ns in enumerate(ns_of):
        for cid, rows in channels:
            write(cid, rows[k], ns, ns, sequence=k)
        for cid, data in by_sample.get(k, ()):
            write(cid, data, ns, ns, sequence=k)


def _absolute(name: str) -> str:
    return name if name.startswith('/') else '/' + name
