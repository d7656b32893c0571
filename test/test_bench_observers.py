"""The bench's observer figures: each observer timed on the same samples, beside the loop
step of the same run (no timing is asserted: the figures belong to the bench)."""

from __future__ import annotations

import math

from teleop_ndob_ros.bench.harness import BENCH_KEYS, paper_loop_setup
from teleop_ndob_ros.bench.observers import VARIANTS, measure_observers
from teleop_ndob_ros.bench.report import markdown


def test_observer_bench_reports_every_variant_beside_the_loop_step() -> None:
    got = measure_observers(paper_loop_setup(0.05)[1], repeats=1)
    assert got['steps'] == 50 and set(got['us_per_step']) == set(VARIANTS)
    for v in VARIANTS:
        assert math.isfinite(got['us_per_step'][v]) and got['us_per_step'][v] >= 0.0
        assert got['share_of_loop'][v] == got['us_per_step'][v] / got['loop_us_per_step']
    assert got['loop_us_per_step'] > 0.0
    result = dict.fromkeys(BENCH_KEYS)
    result.update(observers=got, machine={}, settings={'quick': True}, errors=[],
                  sweep_scenario_steps_per_s={}, sweep_scenario_steps_per_s_cpu={},
                  lockstep_steps_per_s={lay: {'events': None}
                                        for lay in ('per-node', 'sides', 'single')},
                  realtime={})
    assert 'observer CPU us/step, paper' in markdown(result)
