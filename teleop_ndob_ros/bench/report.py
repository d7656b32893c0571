"""The bench object (:func:`~.harness.run_bench`) as Markdown, and both written to a folder
(``teleop-ndob bench --out``): the report, apart from the measurements."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .harness import LOCKSTEP_EXECUTORS, LOCKSTEP_LAYOUTS, SWEEP_SIZES


def _fmt(v: Any, spec: str = ',.0f') -> str:
    if v is None:
        return 'n/a'
    if isinstance(v, list):
        return '[' + ', '.join(_fmt(x, '.3g') for x in v) + ']'
    if isinstance(v, dict):
        return ', '.join(f'{k}: {_fmt(x, ".3g")}' for k, x in v.items())
    return format(v, spec) if isinstance(v, int | float) else str(v)


def markdown(result: dict[str, Any]) -> str:
    """The bench object as a Markdown table."""
    r = result
    rows = [
        ('offline single run, steps/s (wall / CPU)',
         f"{_fmt(r['offline_steps_per_s'])} / {_fmt(r['offline_steps_per_s_cpu'])}"),
        ('naive numpy baseline, steps/s (wall / CPU)',
         f"{_fmt(r['offline_naive_steps_per_s'])} / "
         f"{_fmt(r['offline_naive_steps_per_s_cpu'])}"),
        ('speed-up vs naive (CPU, same run)', _fmt(r['offline_speedup_vs_naive'], '.1f')),
        ('offline UR5 (URDF), steps/s (wall); kernel us/step; loop/kernel (CPU, goal <= 3)',
         f"{_fmt(r.get('offline_urdf_steps_per_s'))}; "
         f"{_fmt(r.get('urdf_kernel_us_per_step'), '.1f')}; "
         f"{_fmt(r.get('urdf_overhead_ratio'), '.1f')}"),
    ]
    ob = r.get('observers') or {}
    for arm, fig in (('paper', ob), ('UR5', ob.get('urdf') or {})):
        per, share = fig.get('us_per_step') or {}, fig.get('share_of_loop') or {}
        rows.append((f'observer CPU us/step, {arm}: NDOB direct, NDOB, momentum, both (loop '
                     'step us; share)', ', '.join(_fmt(per.get(v), '.1f') for v in
                                                  ('ndob_direct', 'ndob', 'momentum', 'both'))
                     + f" ({_fmt(fig.get('loop_us_per_step'), '.1f')}; "
                     + ', '.join(_fmt(share.get(v), '.2f') for v in
                                 ('ndob_direct', 'ndob', 'momentum', 'both')) + ')'))
    for b in SWEEP_SIZES:
        rows.append((f'sweep N = {b}, scenario-steps/s (wall / CPU)',
                     f"{_fmt(r['sweep_scenario_steps_per_s'].get(str(b)))} / "
                     f"{_fmt(r['sweep_scenario_steps_per_s_cpu'].get(str(b)))}"))
    for lay in LOCKSTEP_LAYOUTS:
        for ex in LOCKSTEP_EXECUTORS:
            eff = (r.get('lockstep_efficiency') or {}).get(lay) or {}
            rows.append((f'lockstep {lay}, steps/s (bare chain; efficiency; bare chain with a '
                         'bare recorder; efficiency)',
                         f"{_fmt(r['lockstep_steps_per_s'][lay][ex])} "
                         f"({_fmt(eff.get('bare_chain_steps_per_s'))}; "
                         f"{_fmt(eff.get('ratio'), '.2f')}; "
                         f"{_fmt(eff.get('bare_chain_with_recorder_steps_per_s'))}; "
                         f"{_fmt(eff.get('ratio_with_recorder'), '.2f')})"))
            rows.append((f'lockstep {lay}, CPU us per step, all processes (bare chain; with a '
                         "bare recorder; the ratio the rig's CPU allows on "
                         f"{_fmt(eff.get('cores'))} cores; the rig's CPU per step for 0.7)",
                         f"{_fmt(eff.get('rig_cpu_us_per_step'))} "
                         f"({_fmt(eff.get('bare_chain_cpu_us_per_step'))}; "
                         f"{_fmt(eff.get('bare_chain_with_recorder_cpu_us_per_step'))}; "
                         f"{_fmt(eff.get('cpu_bound'), '.2f')}; "
                         f"{_fmt(eff.get('rig_cpu_us_per_step_at_goal'))})"))
    rt = r.get('rclpy_roundtrip_us') or {}
    rows.append(('rclpy round trip, two processes, us (p99; in-process hop)',
                 f"{_fmt(rt.get('rclpy_roundtrip_us'))} ({_fmt(rt.get('rclpy_roundtrip_p99_us'))};"
                 f" {_fmt(rt.get('calibration_hop_us'), '.1f')})"))
    for lay, fig in (r.get('max_rate_hz') or {}).items():
        rows.append((f'max realtime rate <= 0.1 % missed, {lay}, Hz (round-trip rate; ratio)',
                     f"{_fmt(fig.get('max_rate_hz'))} ({_fmt(fig.get('roundtrip_rate_hz'))}; "
                     f"{_fmt(fig.get('ratio_to_roundtrip'), '.2f')}); tried "
                     f"{_fmt(fig.get('tried'))}"))
    for rate, fig in r['realtime'].items():
        rows.append((f'realtime {rate} Hz', '; '.join(f'{k} {_fmt(v, ".3g")}'
                                                      for k, v in fig.items())))
    for rate, fig in (r.get('realtime_bare') or {}).items():
        rows.append((f'realtime {rate} Hz, rig / bare graph ({fig.get("layout")}, no work per '
                     'hop): missed %, latency p99 us, CPU cores (ratio)',
                     ', '.join(f'{_fmt((fig.get(k) or [None, None])[0], ".3g")} / '
                               f'{_fmt((fig.get(k) or [None, None])[1], ".3g")}'
                               for k in ('missed_pct', 'latency_p99_us', 'cpu_cores'))
                     + f" ({_fmt(fig.get('cpu_ratio'), '.2f')})"))
    rv = r.get('recorder_vs_raw_mcap') or {}
    rows.append(('recorder, msg/s without loss (bare mcap writer; ratio; a bare subscriber '
                 "over the writer: the ceiling; the publisher's highest send rate over the "
                 'writer; the goal)',
                 f"{_fmt(r['recorder_msgs_per_s'])} ({_fmt(rv.get('raw_mcap_msgs_per_s'))}; "
                 f"{_fmt(rv.get('ratio'), '.2f')}; {_fmt(rv.get('ceiling_ratio'), '.2f')}; "
                 f"{_fmt(rv.get('publisher_ratio'), '.2f')}; "
                 f"{_fmt(rv.get('goal_ratio'), '.2f')})"))
    rungs = (r.get('recorder_rungs') or {})
    if rungs:
        rows.append(('recorder ladder: msg/s asked, messages lost by the recorder / the bare '
                     'subscriber',
                     ', '.join(f"{k}: {_fmt(v['lost'][0])} / {_fmt(v['lost'][1])}"
                               for k, v in rungs.items())))
    rb = r.get('recorder_vs_bare_subscriber') or {}
    rows.append(('recorder, msg/s without loss (bare rclpy subscriber, same publisher; ratio)',
                 f"{_fmt(r['recorder_msgs_per_s'])} "
                 f"({_fmt(rb.get('bare_subscriber_msgs_per_s'))}; "
                 f"{_fmt(rb.get('ratio'), '.2f')})"))
    rows.append(('recorder CPU us/msg (bare subscriber; bare mcap writer; bare/recorder; '
                 'writer/bare: the ceiling of recorder_vs_raw_mcap)',
                 f"{_fmt(rb.get('recorder_cpu_us_per_msg'), '.1f')} "
                 f"({_fmt(rb.get('bare_subscriber_cpu_us_per_msg'), '.1f')}; "
                 f"{_fmt(rv.get('raw_mcap_cpu_us_per_msg'), '.1f')}; "
                 f"{_fmt(rb.get('cpu_ratio'), '.2f')}; "
                 f"{_fmt(rb.get('raw_mcap_vs_bare_subscriber_cpu'), '.2f')})"))
    mv = r.get('metrics_vs_anyreader') or {}
    rows.append(('metrics of a 60 s bag, s wall / CPU (AnyReader deserialising it, wall / '
                 'CPU; CPU ratio)',
                 f"{_fmt(r['metrics_60s_bag_s'], '.2f')} / {_fmt(mv.get('metrics_cpu_s'), '.2f')}"
                 f" ({_fmt(mv.get('anyreader_s'), '.2f')} / "
                 f"{_fmt(mv.get('anyreader_cpu_s'), '.2f')}; {_fmt(mv.get('ratio'), '.3f')})"))
    m = r['machine'] or {}
    lines = ['| figure | value |', '|---|---|']
    lines += [f'| {a} | {b} |' for a, b in rows]
    lines.append('')
    lines.append(f"Machine: {m.get('cores')} cores, {m.get('cpu_model')}, load "
                 f"{m.get('load_avg')}; numpy {m.get('numpy')}; "
                 f"{'quick' if r['settings'].get('quick') else 'full'} run.")
    if r['errors']:
        lines.append('')
        lines.append('Not measured / errors:')
        lines += [f'- {e}' for e in r['errors']]
    return '\n'.join(lines) + '\n'


def write_outputs(result: dict[str, Any], out_dir: str | os.PathLike[str]) -> tuple[Path, Path]:
    """``bench.json`` and ``bench.md`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / 'bench.json', out / 'bench.md'
    js.write_text(json.dumps(result, indent=2, sort_keys=True) + '\n')
    md.write_text(markdown(result))
    return js, md

