"""Bilateral runs offline: transparency and observer metrics, and the TDPA comparison figure.

* :func:`bilateral_metrics`: from a :class:`~teleop_ndob_ros.core.simulation.SimResult`, the
  force the operator feels against the disturbance the slave meets (RMS, correlation,
  :func:`~teleop_ndob_ros.core.metrics.transparency_metrics`) and, when the momentum observer
  ran, its estimation error beside the NDOB's; :func:`impedance_metrics`, the impedance
  the operator perceives.
* :func:`tdpa_comparison` and :func:`plot_tdpa`: the spring-wall case (as in
  ``test/test_core_bilateral.py``) at several round-trip delays through the link model, half
  each way, without and with the passivity controller; per joint the master angle, the
  observed energy ``W`` and the damping ``α`` added (matplotlib object API, Agg canvas: no pyplot).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core.bilateral import FeedbackSetup, JointSpring
from ..core.errors import DivergenceError
from ..core.link import LinkSettings
from ..core.metrics import ESTIMATION_KEYS, error_metrics, impedance_fit, transparency_metrics
from ..core.prediction import MasterLinkSetup
from ..core.profiles import Constant
from ..core.simulation import LoopSetup, SimResult, simulate_discrete


def bilateral_metrics(res: SimResult, *, feedback_gain: float | None, t_from_s: float
                      ) -> dict[str, Any]:
    """The transparency block (with feedback) and each observer's estimation error (when
    the loop ran more than the NDOB); empty when the run had neither."""
    out: dict[str, Any] = {'impedance': impedance_metrics(res, t_from_s=t_from_s)}
    if feedback_gain is not None and 'tau_felt' in res.extras:
        out['transparency'] = transparency_metrics(res.extras['tau_felt'], res.d,
                                                   feedback_gain, t=res.t, t_from_s=t_from_s)
        out['transparency']['energy_dissipated_J'] = (
            res.extras['energy_dissipated'][-1].tolist())
    for name in ('ndob', 'momentum'):
        est = res.extras.get(f'd_hat_{name}')
        if est is not None:
            m = error_metrics(res.t, res.q_m, res.q, res.d, est, t_from_s=t_from_s)
            out[f'estimation_{name}'] = {k: m[k] for k in ESTIMATION_KEYS}
    return out


def felt_estimate(res: SimResult) -> np.ndarray:
    """The estimate the master was sent (``estimate_felt``): ``d̂`` unless the observer set
    named another."""
    name = res.meta.get('estimate_felt')
    return res.extras.get(f'd_hat_{name}', res.d_hat)


def impedance_metrics(res: SimResult, *, t_from_s: float) -> dict[str, Any]:
    """The impedance the operator perceives (:func:`~..core.metrics.impedance_fit`):

    * ``perceived``: the felt torque ``τ_felt`` against the master's ``q``, ``q̇`` (None
      without force feedback); transparent: ``K_f K_e``, ``K_f B_e``. The low-frequency
      model: the master's own inertia (``M ω²`` beside ``K``) is left out, as a slow motion
      cannot tell it from a stiffness (``q̈ = -ω² q``);
    * ``rendered``: the estimate the master is sent (``ndob/feedback_estimate``) against
      the master's ``q``, ``q̇``: the environment as the slave side renders it per unit of
      ``K_f`` (``K_e``, ``B_e`` when transparent), the part a bag always has.
    """
    felt = res.extras.get('tau_felt')
    return {
        'perceived': None if felt is None else impedance_fit(
            felt, res.q_m, res.qd_m, t=res.t, t_from_s=t_from_s),
        'rendered': impedance_fit(felt_estimate(res), res.q_m, res.qd_m, t=res.t,
                                  t_from_s=t_from_s)}


def spring_wall_setup(base: LoopSetup, *, gain: float, round_trip_steps: int, tdpa: str,
                      stiffness_Nm_per_rad: float = 100.0, seed: int = 0) -> LoopSetup:
    """``base`` with a joint spring at the slave's start as the environment, the operator
    holding still, the master nudged 0.1 rad off, and the round trip split between the two
    directions of the link model (core/link.py, as the ``link`` node and the feedback path
    of the ROS graph): the master's samples reach the ttc ``D - D // 2`` samples late (no
    prediction, the hold's timeout past that delay), ``d̂`` returns ``D // 2`` samples late;
    ``seed`` seeds the master→slave direction, ``seed + 1`` the way back."""
    q0 = np.asarray(base.q0_slave, dtype=float)
    period_s = 1.0 / base.rate_hz
    forward_s = (round_trip_steps - round_trip_steps // 2) * period_s
    back = LinkSettings(delay_s=round_trip_steps // 2 * period_s)
    return dataclasses.replace(
        base, human_force=Constant(np.zeros(len(np.asarray(base.human_force.value(0.0))))),
        disturbance=JointSpring(stiffness_Nm_per_rad, q0),
        q0_master=q0 + 0.1 * (-1.0) ** np.arange(len(q0)),
        delay_steps=0, max_state_norm=1e3,
        master_link=MasterLinkSetup(LinkSettings(delay_s=forward_s), seed,
                                    timeout_s=forward_s + 0.1),
        feedback=FeedbackSetup(gain=gain, tdpa=tdpa, link=back, link_seed=seed + 1))


def tdpa_comparison(base: LoopSetup, *, gain: float, delays_steps: Sequence[int],
                    modes: Sequence[str] = ('off', 'one_port')) -> dict[tuple[int, str], Any]:
    """One :func:`spring_wall_setup` run per (delay, mode): ``(result, diverged_at_s)``;
    a run that left its envelope is run again up to 0.2 s before it did, so its figure
    shows the growth (``diverged_at_s`` None: it stayed bounded)."""
    out: dict[tuple[int, str], Any] = {}
    for D in delays_steps:
        for mode in modes:
            setup = spring_wall_setup(base, gain=gain, round_trip_steps=D, tdpa=mode)
            try:
                out[(D, mode)] = (simulate_discrete(setup), None)
            except DivergenceError as exc:
                found = re.search(r't = ([0-9.]+) s', str(exc))
                t_div = float(found.group(1)) if found else 0.0
                short = dataclasses.replace(setup, duration_s=max(t_div - 0.2, 0.1))
                out[(D, mode)] = (simulate_discrete(short), t_div)
    return out


def plot_tdpa(runs: dict[tuple[int, str], Any], out_dir: str | Path, *, rate_hz: float,
              q0: Sequence[float]) -> list[Path]:
    """One PNG per delay: rows master angle offset, observed energy ``W`` (without TDPA the
    one-port energy ``-h Σ τ_fb q̇_m``, observed only), damping ``α`` (symlog); one column
    per mode. A diverged run
    is drawn up to shortly before it left its envelope (the title says when)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    delays = sorted({D for D, _ in runs})
    modes = list(dict.fromkeys(m for _, m in runs))
    for D in delays:
        fig = Figure(figsize=(10, 7))
        FigureCanvasAgg(fig)
        axes = fig.subplots(3, len(modes), sharex=True, squeeze=False)
        for c, mode in enumerate(modes):
            r, t_div = runs[(D, mode)]
            axes[0][c].set_title(f'TDPA {mode}, RT {D / rate_hz * 1e3:g} ms'
                                 + ('' if t_div is None else f': diverged at {t_div:g} s'),
                                 fontsize=9)
            axes[0][c].plot(r.t, r.q_m - np.asarray(q0))
            W = r.extras['energy_W']
            if mode == 'off':  # nothing controls it: the one-port energy, observed only
                W = -np.cumsum(r.extras['tau_fb'] * r.qd_m, axis=0) / rate_hz
            axes[1][c].plot(r.t, W)
            axes[2][c].plot(r.t, r.extras['alpha'])
            axes[2][c].set_yscale('symlog', linthresh=1.0)
        axes[0][0].set_ylabel('q_m - q0, rad')
        axes[1][0].set_ylabel('observed energy W, J')
        axes[2][0].set_ylabel('damping α, N m s/rad')
        for ax in axes[-1]:
            ax.set_xlabel('t, s')
        path = out / f'tdpa_rt{D}.png'
        fig.savefig(path, dpi=90)
        paths.append(path)
    return paths
