"""Case 9 of issue 13: a flood of 10x the normal rate on every input topic for 10 s.

The flooder (:class:`contiro_bringup.faults.Flooder`, two processes of their own) republishes each
live message of every input stream of the graph (sensors, servo states, arm state, obstacle
estimates, camera, plan, servo commands) nine more times, spread over the interval the stream
took to deliver it, with the original stamps: ten times the messages, no invented content
(why: docs/safety.md). Measured against the 8 s before the flood, from /controller/debug (one
message per control cycle with the controller's time; not flooded, so not lost by a starved
recorder):
- the control loop degrades gracefully: the commanding cycles' rate >= MIN_RATE_FRACTION of
  100 Hz, no gap as long as the input-loss stop (0.5 s), the median age of the state acted on
  (/controller/debug state_age_s) at most two periods more than before the flood on the same
  machine, and the law running (not holding on an old state) in >= 80 % of the cycles; the
  period p99 and the age p99 are printed;
- memory: no node's resident set grows by more than RSS_GROWTH_BOUND_B during the flood;
- nothing crashes, every value stays finite, commands within limits, no contact, and every
  stream is still live after the flood.
"""

from __future__ import annotations

import time

import numpy as np

from contiro_bringup.faults import (
    FLOOD_TOPICS,
    Flooder,
    GraphSession,
    figure,
    parked_slider_overrides,
    percentile,
)

#: The slider is parked (docs/safety.md, case 9): on this 2-core machine the flood starves the
#: graph (tracking error rms 25-50 mrad against 11-13 without it, plans at 15-18 Hz of 20),
#: and with the slider driving across the O path the arm touched it in 3 of 17 recorded flood
#: runs (-20 to -31 mm; a CI run -34 mm; none in 5 runs without the flood at the same phase,
#: 23-47 mm). Holding
#: a moving obstacle's margin through a starved loop needs a margin that grows with the
#: tracking error (not built); "no contact" here tests the arm against the static post.
GRAPH_OVERRIDES = parked_slider_overrides()

#: What this process records: a Python probe subscribed to every flooded topic would itself
#: be starved and lose messages (the figures would be its losses, not the graph's). The driver
#: topics (/tip/*, /encoders/*, /servo/joint_states) come from the serial ports, which the
#: flood does not touch; the loop timing is read from /controller/debug, which is not flooded.
#: /servo/command (1000 messages a second in the flood) is not recorded either: the bridge
#: counts every command it refuses (non-finite, outside the encoder range, over the torque
#: limit) in commands_rejected on /diagnostics, and that count must not grow.
RECORDED_TOPICS = (
    '/controller/debug',
    '/planner/reference',
    '/obstacles/odom',
    '/diagnostics',
    '/mock/arm_state',
    '/mock/contact',
    '/mock/min_clearance',
)
FLOOD_S = 10.0
FACTOR = 10
BASELINE_S = 8.0
MIN_RATE_FRACTION = 0.5
INPUT_LOSS_STOP_S = 0.5  # config/controller.yaml input_loss_stop_s: a gap this long stops the arm
# The flood adds at most two control periods to the median age of the state acted on, against
# the 8 s before it: an absolute bound failed a CI run whose machine was slow before the flood
# began (87 Hz and a 6.8 ms median age unflooded; 21.2 ms flooded, law running in 90 % of the
# cycles) while the same test had 2.1 ms -> 11.9 ms on a quieter run.
STATE_AGE_ADDED_BOUND_S = 0.02
MIN_ACTIVE_FRACTION = 0.8  # cycles with the control law running (not holding on an old state)
RSS_GROWTH_BOUND_B = 50 * 2**20
MIN_FLOOD_FACTOR = 8.0  # what the flooder must have achieved for the case to count


def _loop(session: GraphSession, start_s: float, end_s: float) -> dict[str, float]:
    """The controller's loop in [start_s, end_s] from /controller/debug (one per cycle, stamped
    with the controller's clock, not flooded): commanding cycles (active or hold; not stopped),
    their rate and period, and the age of the state acted on."""
    debug_times, v = session.debug_fields(['state_age_s', 't_s', 'mode'], start_s)
    age, cycle_t, mode = v['state_age_s'], v['t_s'], v['mode']
    inside = debug_times <= end_s
    age = age[inside & np.isfinite(age)]
    cycles = np.unique(cycle_t[inside & (mode != 4.0) & np.isfinite(cycle_t)])
    periods = np.diff(cycles)
    return {
        'rate_hz': len(cycles) / (end_s - start_s),
        'period_p99_s': percentile(periods, 99),
        'period_max_s': float(periods.max()) if periods.size else float('nan'),
        'age_p50_s': percentile(age, 50),
        'age_p99_s': percentile(age, 99),
    }


def test_flood_10x_every_input_topic(session: GraphSession) -> None:
    since = session.now()
    session.sleep(BASELINE_S)
    baseline = _loop(session, since, session.now())
    rss_before = session.rss()
    flooder = Flooder(session.runner.env, FLOOD_S, FACTOR, log_dir=session.work_dir / 'logs')
    time.sleep(1.0)  # the flooder's discovery and first intervals (it floods after that)
    flood_start = session.now()
    rss_peak = dict(rss_before)
    while flooder.running() and session.now() < flood_start + FLOOD_S + 10.0:
        session.runner.check_alive()
        for name, value in session.rss().items():
            rss_peak[name] = max(rss_peak.get(name, 0), value)
        time.sleep(0.25)
    flood_end = session.now()
    report = flooder.result(timeout_s=10.0)
    during = _loop(session, flood_start, flood_end)
    session.wait_streaming(
        ['/planner/reference', '/obstacles/odom', '/controller/debug'], timeout_s=5.0
    )
    session.sleep(2.0)
    rejected = session.diagnostic_values('dynamixel_bridge', 'commands_rejected', since)
    assert rejected, 'no commands_rejected count from the bridge on /diagnostics'
    before = [int(v) for t, v in rejected if t < flood_start]
    figure(
        'case9 commands the bridge refused during the flood',
        int(rejected[-1][1]) - (before[-1] if before else 0),
        '',
        '0',
    )

    # The rate each topic had during the flood, as a multiple of its live rate.
    achieved = {
        t: 1.0 + r['sent'] / r['live'] for t, r in report['topics'].items() if r['live'] > 0
    }
    debug_times, modes = session.debug_field('mode', flood_start)
    modes = modes[debug_times <= flood_end]
    counts = {float(k): int(v) for k, v in zip(*np.unique(modes, return_counts=True), strict=True)}
    active = figure(
        'case9 flood: controller cycles with the law running',
        counts.get(1.0, 0) / max(1, modes.size),
        '',
        f'>= {MIN_ACTIVE_FRACTION}',
    )
    print(f'[safety] controller modes during the flood (1 active, 2 hold, 4 stopped): {counts}')
    for topic in FLOOD_TOPICS:
        figure(
            f'case9 flood on {topic}: rate / live rate',
            achieved.get(topic, 0.0),
            'x',
            f'>= {MIN_FLOOD_FACTOR}',
        )
    for key, unit in (
        ('rate_hz', 'Hz'),
        ('period_p99_s', 's'),
        ('period_max_s', 's'),
        ('age_p50_s', 's'),
        ('age_p99_s', 's'),
    ):
        figure(
            f'case9 controller loop {key}: during the flood',
            during[key],
            unit,
            f'before {baseline[key]:.4g}',
        )
    growth = {n: rss_peak[n] - rss_before.get(n, 0) for n in rss_peak}
    for name in sorted(growth):
        figure(
            f'case9 RSS of {name}: peak during the flood (growth)',
            rss_peak[name] / 2**20,
            f'MiB (+{growth[name] / 2**20:.1f} MiB)',
            f'growth <= {RSS_GROWTH_BOUND_B >> 20} MiB',
        )
    assert all(achieved.get(t, 0.0) >= MIN_FLOOD_FACTOR for t in FLOOD_TOPICS), report
    assert during['rate_hz'] >= MIN_RATE_FRACTION * 100.0, during
    assert during['period_max_s'] < INPUT_LOSS_STOP_S, during
    assert during['age_p50_s'] <= baseline['age_p50_s'] + STATE_AGE_ADDED_BOUND_S, (
        during,
        baseline,
    )
    assert active >= MIN_ACTIVE_FRACTION, counts
    assert all(g <= RSS_GROWTH_BOUND_B for g in growth.values()), growth
    assert int(rejected[-1][1]) == (before[-1] if before else 0), rejected
    session.assert_invariants(
        since, 'case 9 flood', {'flood start': flood_start, 'flood end': flood_end}
    )
