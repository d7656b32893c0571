"""Run metrics: one definition shared by ``simulate``, ``run`` and ``metrics BAG``; the
resampling of a recorded stream onto another's timeline, and the rate and jitter of a
stream from its stamps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .validation import FloatArray


def error_metrics(t_s: FloatArray, q_m: FloatArray, q: FloatArray, d: FloatArray | None,
                  d_hat: FloatArray, *, t_from_s: float) -> dict[str, object]:
    """RMS and max of the tracking error ``e = q - q_m`` (rad) and the estimation error
    ``e_d = d - d̂`` (N m) per joint, and the max of their Euclidean norms, over
    ``t >= t_from_s``. Rows are samples, columns joints; non-finite rows are refused.
    With ``d = None`` (a real slave: the disturbance is unknown) the estimation values are
    None."""
    sel = np.asarray(t_s) >= t_from_s - 1e-12
    if not np.any(sel):
        raise ValueError(f't_from_s = {t_from_s} is after the last sample ({t_s[-1]} s)')
    e = (np.asarray(q) - np.asarray(q_m))[sel]
    ed = None if d is None else (np.asarray(d) - np.asarray(d_hat))[sel]
    for name, a in (('tracking error', e), ('estimation error', ed)):
        if a is None:
            continue
        if not np.all(np.isfinite(a)):
            raise ValueError(f'{name} holds non-finite values after t_from_s = {t_from_s}')
    return {
        'samples': int(sel.sum()),
        'tracking_rms_rad': np.sqrt(np.mean(e**2, axis=0)).tolist(),
        'tracking_max_rad': np.max(np.abs(e), axis=0).tolist(),
        'tracking_norm_max_rad': float(np.max(np.linalg.norm(e, axis=1))),
        'estimation_rms': None if ed is None else np.sqrt(np.mean(ed**2, axis=0)).tolist(),
        'estimation_max': None if ed is None else np.max(np.abs(ed), axis=0).tolist(),
        'estimation_norm_max': (None if ed is None
                                else float(np.max(np.linalg.norm(ed, axis=1)))),
    }


#: the per-observer estimation keys (``estimation_ndob``, ``estimation_momentum``)
ESTIMATION_KEYS = ('estimation_rms', 'estimation_max', 'estimation_norm_max')


def impedance_fit(force: FloatArray, q: FloatArray, qd: FloatArray,
                  qdd: FloatArray | None = None, *, t: FloatArray, t_from_s: float
                  ) -> dict[str, object]:
    """The impedance a port shows: the least-squares fit, over ``t >= t_from_s``, of
    ``force ≈ f_0 - K q - B q̇ (- M q̈)`` (rows samples, columns joints; ``K``, ``B``, ``M``
    full ``n x n``, the force pushing back positive-definite for a passive spring). The
    low-frequency transmitted impedance of Lawrence 1993 ("Stability and transparency in
    bilateral teleoperation", IEEE T-RA 9(5)) and Hashtrudi-Zaad & Salcudean 2001 (IJRR
    20(6)) in the time domain: a transparent loop shows the environment's ``K``, ``B``.

    :return: ``stiffness_Nm_per_rad`` ``K``, ``damping_Nms_per_rad`` ``B`` (and
        ``inertia_kgm2`` ``M`` with ``qdd``) as nested lists ``[row][col]``, ``offset_Nm``,
        and ``r2`` per joint (the share of the force's variance the fit explains).
    """
    sel = np.asarray(t) >= t_from_s - 1e-12
    f = np.asarray(force, dtype=float)[sel]
    cols = [np.asarray(x, dtype=float)[sel] for x in (q, qd) + (() if qdd is None else (qdd,))]
    n = f.shape[1]
    X = np.hstack([np.ones((f.shape[0], 1)), *[-c for c in cols]])
    if f.shape[0] < X.shape[1] or not (np.isfinite(X).all() and np.isfinite(f).all()):
        raise ValueError(f'impedance fit: {f.shape[0]} finite samples after t_from_s = '
                         f'{t_from_s}, expected at least {X.shape[1]}')
    coef = np.linalg.lstsq(X, f, rcond=None)[0]  # (1 + k n, n): column j explains f_j
    res = f - X @ coef
    var = ((f - f.mean(axis=0))**2).sum(axis=0)
    r2 = [None if v == 0.0 else float(1.0 - (e * e).sum() / v) for e, v in zip(res.T, var)]
    names = ('stiffness_Nm_per_rad', 'damping_Nms_per_rad', 'inertia_kgm2')
    out: dict[str, object] = {'offset_Nm': coef[0].tolist(), 'r2': r2}
    for i in range(len(cols)):
        out[names[i]] = coef[1 + i * n:1 + (i + 1) * n].T.tolist()  # [row j][col i]
    return out


def transparency_metrics(tau_felt: FloatArray, d: FloatArray, K_f: float, *, t: FloatArray,
                         t_from_s: float) -> dict[str, object]:
    """How well the operator feels the slave's disturbance, per joint over
    ``t >= t_from_s``: the RMS of ``τ_felt - K_f d`` (N m), the correlation of ``τ_felt``
    with ``d`` (Pearson; None where either is constant), and the RMS of each."""
    sel = np.asarray(t) >= t_from_s - 1e-12
    if not np.any(sel):
        raise ValueError(f't_from_s = {t_from_s} is after the last sample ({t[-1]} s)')
    felt, dd = np.asarray(tau_felt)[sel], np.asarray(d)[sel]
    if not (np.isfinite(felt).all() and np.isfinite(dd).all()):
        raise ValueError(f'felt force or disturbance non-finite after t_from_s = {t_from_s}')
    corr: list[float | None] = []
    for j in range(felt.shape[1]):
        a, b = felt[:, j] - felt[:, j].mean(), dd[:, j] - dd[:, j].mean()
        den = float(np.sqrt((a * a).sum() * (b * b).sum()))
        corr.append(None if den == 0.0 else float((a * b).sum() / den))
    return {
        'feedback_gain': float(K_f),
        'felt_rms_Nm': np.sqrt(np.mean(felt**2, axis=0)).tolist(),
        'disturbance_rms_Nm': np.sqrt(np.mean(dd**2, axis=0)).tolist(),
        'felt_rms_error_Nm': np.sqrt(np.mean((felt - K_f * dd)**2, axis=0)).tolist(),
        'felt_disturbance_correlation': corr,
    }


def signal_summary(t_s: FloatArray, x: FloatArray, *, t_from_s: float
                   ) -> dict[str, object]:
    """RMS and max of ``|x|`` per column over ``t >= t_from_s`` (a command ``τ`` or an
    estimate ``d̂``, N m); ``samples`` 0 and None values when no row is in the window."""
    sel = np.asarray(t_s) >= t_from_s - 1e-12
    a = np.asarray(x)[sel]
    if a.shape[0] == 0:
        return {'samples': 0, 'rms': None, 'max': None}
    return {'samples': int(a.shape[0]), 'rms': np.sqrt(np.mean(a**2, axis=0)).tolist(),
            'max': np.max(np.abs(a), axis=0).tolist()}


@dataclass(frozen=True)
class Interpolated:
    """A signal resampled onto reference times by :func:`interpolate_linear`.

    :param values: (N, n) the signal at the reference times (NaN where not ``ok``).
    :param ok: (N,) a reference time lies within the source's span, bracketed by two source
        samples at most ``gap_ns`` apart (or equal to a source stamp).
    :param exact: (N,) the reference time equals a source stamp (the value is copied).
    :param used: (M,) the source sample takes part in at least one ``ok`` value with a
        weight above zero.
    """

    values: FloatArray
    ok: npt.NDArray[np.bool_]
    exact: npt.NDArray[np.bool_]
    used: npt.NDArray[np.bool_]


def interpolate_linear(t_ref_ns: npt.ArrayLike, t_src_ns: npt.ArrayLike,
                       y_src: npt.ArrayLike, *, gap_ns: int) -> Interpolated:
    """Linear interpolation in time of ``y_src(t_src)`` at ``t_ref``, without extrapolation.

    For a reference time ``t`` with source stamps ``t_a <= t <= t_b`` (neighbours):
    ``y(t) = y_a + (t - t_a) / (t_b - t_a) (y_b - y_a)``, computed only when
    ``t_b - t_a <= gap_ns``; where ``t`` equals a source stamp the source value is copied
    unchanged (so equal timelines give the source bit for bit). Times are integer ns; the
    differences are formed in int64 before the division, so wall-clock stamps (about 1.8e18
    ns) lose no precision.

    :param t_ref_ns: (N,) reference stamps, ns.
    :param t_src_ns: (M,) source stamps, ns, strictly increasing.
    :param y_src: (M, n) source values, one row per stamp.
    :param gap_ns: the longest source interval interpolated across, ns.
    :raises ValueError: if ``t_src_ns`` is not strictly increasing or the shapes differ.
    """
    tr = np.asarray(t_ref_ns, dtype=np.int64).reshape(-1)
    ts = np.asarray(t_src_ns, dtype=np.int64).reshape(-1)
    y = np.asarray(y_src, dtype=float)
    if y.ndim != 2 or y.shape[0] != ts.shape[0]:
        raise ValueError(f'y_src: expected shape ({ts.shape[0]}, n), got {y.shape}')
    if ts.size > 1 and not bool(np.all(np.diff(ts) > 0)):
        raise ValueError('t_src_ns: expected strictly increasing stamps')
    n_ref, n_src = tr.shape[0], ts.shape[0]
    values = np.full((n_ref, y.shape[1]), np.nan)
    ok = np.zeros(n_ref, dtype=bool)
    used = np.zeros(n_src, dtype=bool)
    if n_src == 0:
        return Interpolated(values, ok, ok.copy(), used)
    hi = np.searchsorted(ts, tr, side='left')  # first source stamp >= t
    exact = (hi < n_src) & (ts[np.minimum(hi, n_src - 1)] == tr)
    values[exact] = y[hi[exact]]
    used[hi[exact]] = True
    between = ~exact & (hi > 0) & (hi < n_src)
    lo_i, hi_i = hi[between] - 1, hi[between]
    span = ts[hi_i] - ts[lo_i]
    close = span <= gap_ns
    idx = np.flatnonzero(between)[close]
    lo_i, hi_i, span = lo_i[close], hi_i[close], span[close]
    w = ((tr[idx] - ts[lo_i]) / span)[:, None]
    values[idx] = y[lo_i] + w * (y[hi_i] - y[lo_i])
    used[lo_i] = True
    used[hi_i] = True
    ok[exact] = True
    ok[idx] = True
    return Interpolated(values, ok, exact, used)


def stamp_timing(stamps_ns: npt.ArrayLike) -> dict[str, float | int | None]:
    """Rate and jitter of a stream from its own stamps (ns, increasing, no repeats).

    ``rate_hz = 1 / median(Δt)``; ``mean_rate_hz = (N - 1) / (t_N - t_1)`` (lower when
    samples are missing); the jitter is the spread of the intervals ``Δt`` about their
    median: ``jitter_rms_us`` their standard deviation, ``jitter_p99_us`` and
    ``jitter_max_us`` the 99th percentile and the max of ``|Δt - median(Δt)|``, µs.
    All None with fewer than two stamps.
    """
    t = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    out: dict[str, float | int | None] = {'samples': int(t.size)}
    if t.size < 2:
        out.update(rate_hz=None, mean_rate_hz=None, jitter_rms_us=None, jitter_p99_us=None,
                   jitter_max_us=None)
        return out
    dt = np.diff(t).astype(float)
    med = float(np.median(dt))
    dev = np.abs(dt - med)
    out.update(rate_hz=1e9 / med if med > 0 else None,
               mean_rate_hz=(t.size - 1) * 1e9 / float(t[-1] - t[0]) if t[-1] > t[0] else None,
               jitter_rms_us=float(np.std(dt)) / 1e3,
               jitter_p99_us=float(np.percentile(dev, 99)) / 1e3,
               jitter_max_us=float(np.max(dev)) / 1e3)
    return out
