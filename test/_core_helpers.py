"""Helpers shared by the ``test_core_*`` modules: the paper's setup and its expensive runs.

A closed-loop run takes a second or more (a 60 s run at 1 kHz is 60 000 steps), so
:func:`loop_run` computes each run the loop and bound tests share once per session.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from teleop_ndob_ros.core import (
    Constant,
    LoopSetup,
    PaperDisturbance,
    PaperHumanForce,
    SimResult,
    TwoLinkArm,
    TwoLinkParams,
    simulate_continuous,
    simulate_discrete,
)

# Paper Section VI.
PAPER_L = np.array([[0.0, -1.0], [100.0, 10.0]])  # (46)
PAPER_P1 = 10.0 * np.eye(2)
PAPER_P2 = 10.0 * np.eye(2)
PAYLOAD_KG = 30.0
# docs/equations.md: both arms start at rest here (upper arm along x, forearm along y).
Q0 = np.array([0.0, np.pi / 2])

PAPER_DURATION_S = 60.0
T_FROM_S = 10.0
# The delay comparison only needs the loop past its initial transient, so it runs shorter.
DELAY_DURATION_S = 20.0
# Remark 2 runs: long enough for e^{-5 t} (slowest mode of -L) and e^{-1.13 t} (of A, p = 10 I)
# to have died out many times over.
REMARK2_DURATION_S = 20.0
CONSTANT_D = np.array([10.0, 50.0])  # the offsets of (47)


def master_arm() -> TwoLinkArm:
    """The paper's master: no payload, (38)-(40)."""
    return TwoLinkArm(TwoLinkParams())


def slave_arm() -> TwoLinkArm:
    """The paper's slave: 30 kg at the end-effector, (41)-(43)."""
    return TwoLinkArm(TwoLinkParams(payload_kg=PAYLOAD_KG))


def paper_setup(**overrides: Any) -> LoopSetup:
    """The paper scenario as core objects; keyword arguments replace any field."""
    slave = slave_arm()
    fields: dict[str, Any] = {
        'master': master_arm(), 'slave': slave, 'ndob_model': slave, 'ttc_model': slave,
        'L': PAPER_L, 'p1': PAPER_P1, 'p2': PAPER_P2,
        'human_force': PaperHumanForce(), 'disturbance': PaperDisturbance(),
        'q0_master': Q0, 'qd0_master': np.zeros(2), 'q0_slave': Q0, 'qd0_slave': np.zeros(2),
        'rate_hz': 1000.0, 'duration_s': PAPER_DURATION_S,
    }
    fields.update(overrides)
    return LoopSetup(**fields)


def run(mode: str, overrides: dict[str, Any]) -> SimResult:
    """One closed-loop run of :func:`paper_setup` with ``overrides``; a top-level function
    so that a worker process can run it."""
    setup = paper_setup(**overrides)
    if mode == 'continuous':
        return simulate_continuous(setup)
    return simulate_discrete(setup)


# name -> (mode, overrides) of every run shared across tests.
LOOP_RUNS: dict[str, tuple[str, dict[str, Any]]] = {
    'observer': ('discrete', {}),
    'no_observer': ('discrete', {'use_observer': False}),
    'continuous': ('continuous', {}),
    'delay_1': ('discrete', {'delay_steps': 1, 'duration_s': DELAY_DURATION_S}),
    'delay_3': ('discrete', {'delay_steps': 3, 'duration_s': DELAY_DURATION_S}),
    'constant_d': ('discrete', {'disturbance': Constant(CONSTANT_D),
                                'duration_s': REMARK2_DURATION_S}),
    'zero_d': ('discrete', {'disturbance': Constant(np.zeros(2)),
                            'duration_s': REMARK2_DURATION_S}),
}


@functools.cache
def loop_run(name: str) -> SimResult:
    """The run ``name`` of :data:`LOOP_RUNS`, computed once per session."""
    mode, overrides = LOOP_RUNS[name]
    return run(mode, overrides)


class LoopRuns(Mapping[str, SimResult]):
    """:data:`LOOP_RUNS` by name, each computed on first access (see :func:`loop_run`)."""

    def __getitem__(self, name: str) -> SimResult:
        return loop_run(name)

    def __iter__(self) -> Iterator[str]:
        return iter(LOOP_RUNS)

    def __len__(self) -> int:
        return len(LOOP_RUNS)


def window(res: SimResult, t0_s: float, t1_s: float) -> np.ndarray:
    """Boolean mask of the samples with ``t0_s <= t <= t1_s``."""
    return (res.t >= t0_s - 1e-12) & (res.t <= t1_s + 1e-12)


def truncate(res: SimResult, t_end_s: float) -> SimResult:
    """The first ``t_end_s`` seconds of a run. The loop is causal and deterministic, so this
    equals a run of that duration."""
    sel = window(res, 0.0, t_end_s)
    return SimResult(t=res.t[sel], q_m=res.q_m[sel], qd_m=res.qd_m[sel],
                     qdd_m=res.qdd_m[sel], force=res.force[sel], q=res.q[sel],
                     qd=res.qd[sel], tau=res.tau[sel], tau_applied=res.tau_applied[sel],
                     d=res.d[sel], d_hat=res.d_hat[sel], meta=dict(res.meta))
