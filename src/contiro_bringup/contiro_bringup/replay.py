"""Replay regression: run nodes against a bag's inputs and compare their outputs with the bag's.

:func:`replay_regression` starts the chosen nodes of config/graphs/sim_topics.yaml (observer,
replanner, controller) as real processes with ``use_sim_time:=true`` and their config YAMLs,
plays the bag's inputs of that node set (topics the chosen nodes consume and do not produce)
with /clock from the bag's receive stamps, records the nodes' outputs into a new bag and
compares them with the outputs recorded in the original bag:

* /arm/state (observer): matched by header stamp. The observer stamps it with the stamp of the
  sensor sample it was computed from, and its arm differentiator only sees sample stamps and
  values, so the same samples give bit-equal states (``Tolerances.arm_equal`` 1e-9); most
  matched states must be equal (``min_equal_fraction``), the rest (after a sample one of the
  two runs lost: best-effort topics) within looser bounds. Coasting messages (stamped from
  the node clock when a sample is late) cannot match and are not compared.
* /obstacles/odom (observer, node-clock stamps at 100 Hz): per obstacle id, each replayed
  estimate is compared with the recorded one nearest in time (within 20 ms), the recorded one
  extrapolated to the replayed stamp with its own velocity (as the observer does). Position
  [m] and velocity [m/s] errors.
* /planner/reference (replanner, 20 Hz timer): each replayed plan against the recorded plan
  nearest in time (within half a period), both sampled (the controller's cubic Hermite,
  :class:`contiro_control.controller.SampledReference`) at common absolute times of their
  horizons. Bending error [rad].
* /servo/command (controller, 100 Hz timer): the recorded commands interpolated linearly to
  each replayed command's stamp, during the hold before the task starts only (an open-loop
  replay of the controller drifts once the arm moves: see :class:`Tolerances`). Servo angle
  error [rad].

Timer-driven outputs cannot be equal: in the replay the timers fire on the simulated clock's
grid, in the recording on the wall clock's, so the tick times differ by up to a period; and the
STO-MPC's sampling and warm start depend on which ticks solved. Their tolerances
(:class:`Tolerances`) are set from measured replay-vs-recording differences with a margin, and
must stay well below what a wrong parameter produces (the negative test).

Before playing, /clock is set to the bag's start so that no node takes an input while its sim
time is still 0. The first seconds (``Tolerances.skip_s``) of the timer-driven outputs are not
compared: obstacle tracks start from the first camera samples each run received.

The same module cuts the recordings (:func:`trim_to_first_state`, :func:`write_window`) used by
scripts/make_replay_bag.py.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SENSOR_TOPICS = (
    '/servo/joint_states',
    '/encoders/joint_states',
    '/tip/imu',
    '/tip/range',
    '/camera/obstacles',
)
INPUT_TOPICS = SENSOR_TOPICS
OUTPUT_TOPICS = ('/arm/state', '/obstacles/odom', '/planner/reference', '/servo/command')

# What each node of sim_topics consumes and produces (of the topics above).
NODE_IO: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    'observer': (
        ('/servo/joint_states', '/encoders/joint_states', '/tip/range', '/camera/obstacles'),
        ('/arm/state', '/obstacles/odom'),
    ),
    'replanner': (('/arm/state', '/obstacles/odom'), ('/planner/reference',)),
    'controller': (
        ('/arm/state', '/planner/reference', '/tip/imu', '/servo/joint_states'),
        ('/servo/command',),
    ),
}
DEFAULT_NODES = ('observer', 'replanner', 'controller')
# Output stamps computed from float seconds are within float64 resolution of the input stamps
# (2.4e-7 s at 1.8e9 s): stamps closer than this are the same sample.
STAMP_SLACK_NS = 1000


# ---------------------------------------------------------------------------------- bag cutting
def write_window(
    source: str | Path,
    output: str | Path,
    start_ns: int,
    end_ns: int,
    topics: Iterable[str] | None = None,
    compress: bool = False,
) -> dict[str, int]:
    """Copy the messages of ``source`` with receive stamps in [start_ns, end_ns] to ``output``.

    Raw CDR is copied unchanged, with each topic's type and offered QoS (rosbag2 v9, MCAP;
    ``compress``: rosbag2 file compression, zstd, which ``ros2 bag`` and rosbags read).
    Returns the message count per topic.
    """
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    wanted = set(topics) if topics is not None else None
    counts: dict[str, int] = {}
    with Reader(Path(source)) as reader:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        writer = Writer(Path(output), version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            writer.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
        writer.open()
        try:
            targets = {}
            for c in sorted(connections, key=lambda c: c.topic):
                targets[c.id] = writer.add_connection(
                    c.topic,
                    c.msgtype,
                    typestore=typestore,
                    offered_qos_profiles=list(getattr(c.ext, 'offered_qos_profiles', [])),
                )
                counts[c.topic] = 0
            for connection, stamp_ns, data in reader.messages(connections=connections):
                if start_ns <= stamp_ns <= end_ns:
                    writer.write(targets[connection.id], stamp_ns, data)
                    counts[connection.topic] += 1
        finally:
            writer.close()
    return counts


def trim_to_first_state(
    source: str | Path,
    output: str | Path,
    duration_s: float,
    compress: bool = True,
    require_exact: bool = False,
) -> str:
    """Keep ``duration_s`` of a recording from the sample the first /arm/state came from.

    The window starts at the receive stamp of the first servo/encoder sample whose header stamp
    equals the first recorded /arm/state's stamp, so a replayed observer starts from the same
    sample as the recorded one (earlier samples, which the observer did not get, are dropped).
    ``require_exact`` raises ValueError when that sample was not recorded (the recorder was
    matched late); otherwise the window starts at the next sample. Returns a description.
    """
    from contiro_bringup.bag import read_messages

    arm_topics = ('/servo/joint_states', '/encoders/joint_states')
    messages = read_messages(source, ('/arm/state', *arm_topics))
    states = [(t, m) for topic, t, m in messages if topic == '/arm/state']
    if not states:
        raise ValueError(f'{source}: no /arm/state recorded')
    first_stamp = _stamp_ns(states[0][1].header.stamp)
    samples = [(t, _stamp_ns(m.header.stamp)) for topic, t, m in messages if topic in arm_topics]
    # The observer's stamps went through float seconds (~240 ns resolution at 1.8e9 s).
    exact = [t for t, s in samples if abs(s - first_stamp) <= STAMP_SLACK_NS]
    if require_exact and not exact:
        raise ValueError(
            f'{source}: the sample of the first /arm/state (stamp {first_stamp}) was not '
            'recorded: the recorder missed the start'
        )
    if exact:
        start_ns = min(exact)
        how = 'exact'
    else:  # the recorder lost that sample: start at the next one (the observer then converges)
        later = [t for t, s in samples if s > first_stamp + STAMP_SLACK_NS]
        if not later:
            raise ValueError(f'{source}: no arm sample after the first /arm/state')
        start_ns = min(later)
        how = 'next sample (first one not recorded)'
    end_ns = start_ns + round(duration_s * 1e9)
    counts = write_window(
        source, output, start_ns, end_ns, (*INPUT_TOPICS, *OUTPUT_TOPICS), compress=compress
    )
    return f'window from the first /arm/state sample ({how}), {sum(counts.values())} messages'


# ---------------------------------------------------------------------------------- report
@dataclass(frozen=True)
class Tolerances:
    """Pass limits of the comparisons. ``*_rms_*``: limits on the RMS, the others on the max.

    Measured on the shipped bag (replays on a loaded 2-core machine, load average 6-7) and on
    two other recordings; the limits keep a margin of about 2x over the worst replay seen:

    * /arm/state, matched by stamp: ``arm_equal`` 1e-9 and ``min_equal_fraction`` 0.9 carry the
      test: with the same samples the differentiator is bit-equal (measured 96-99 % of the
      matched states exactly equal, the remaining differences are exactly 0, not 1e-15). The
      others follow a sample that one of the two runs lost (sensor topics are best effort)
      until the differentiator re-converges a few samples later: measured max 3.0e-3 rad /
      0.58 rad/s, RMS 1.5e-4 rad / 0.044 rad/s, so ``arm_position_rad`` 0.01,
      ``arm_position_rms_rad`` 1e-3, ``arm_velocity_rad_s`` 1.5, ``arm_velocity_rms_rad_s`` 0.1.
      A 4x differentiator gain keeps the max inside these bounds but fails the equality (53 %
      equal: only the states at rest) and the velocity RMS (0.14 rad/s).
    * /obstacles/odom (after ``skip_s``): the recorded estimate nearest in time (within 20 ms)
      extrapolated with its velocity; the difference is the camera updates (2 mm noise) that
      fall between the two stamps and the track (re)initialisations at the slider reversals:
      measured max 8.0e-3 m / 0.030 m/s, RMS 1.2e-3 m / 5e-3 m/s; one fresh-clone CI run with
      the bag re-recorded for issue 13 reached max 0.042 m / 0.21 m/s at RMS 1.6e-3 m /
      8.8e-3 m/s (a re-initialisation one run made and the other did not), hence max bounds of
      0.05 m / 0.25 m/s; the RMS bounds carry the comparison.
    * /planner/reference (after ``skip_s``): the whole horizon (``reference_horizon_s`` 0.5 s)
      of the nearest plan in time. STO-MPC plans are random draws (1024 samples); a replay makes
      a different number of solves, so its draws differ: measured RMS 0.08-0.10 rad, max up to
      0.52 rad (a single plan), the same order as a different ``seed`` (RMS 0.063 rad). Hence
      only the RMS is a real limit (0.14 rad; a task radius of 0.15 m instead of 0.2 m gives
      0.16-0.18 rad); ``reference_rad`` 0.8 rad only catches plans going somewhere else.
    * /servo/command: compared from ``skip_s`` to ``command_until_s`` 1.0 s, the hold before
      the replanner's first plan (start_delay_s = 1 s after the first state, then the next
      tick: the two runs' first plans are up to a replanning period, 50 ms, apart, which shifts
      the whole task by that much). Measured there: max 6e-4 rad (slowly growing, see below);
      limits 4e-3 rad max, 2e-3 rad RMS (a controller that assumes unloaded cables,
      ``cables_preloaded:=false``, is off by RMS 8.6e-3 rad). Later the replayed controller
      drifts without bound (0.3 rad per second of task): its momentum disturbance observer and
      adaptive gain integrate the difference between the torque it commands and the recorded
      motion, which answered the recorded commands, not the replayed ones (an open-loop
      replay has no feedback), so the commands of the task phase cannot be compared.
    * ``min_match_fraction`` 0.5: the recorders drop messages of the depth-1 reliable topics
      under load (measured 78-100 % matched); a replay that produces nothing still fails.
    """

    arm_equal: float = 1e-9
    min_equal_fraction: float = 0.9
    arm_position_rad: float = 0.01
    arm_position_rms_rad: float = 1e-3
    arm_velocity_rad_s: float = 1.5
    arm_velocity_rms_rad_s: float = 0.1
    min_match_fraction: float = 0.5
    odom_position_m: float = 0.05
    odom_position_rms_m: float = 3e-3
    odom_velocity_m_s: float = 0.25
    odom_velocity_rms_m_s: float = 0.015
    reference_horizon_s: float = 0.5
    reference_rad: float = 0.8
    reference_rms_rad: float = 0.14
    command_rad: float = 4e-3
    command_rms_rad: float = 2e-3
    skip_s: float = 0.5
    command_until_s: float = 1.0


@dataclass
class TopicComparison:
    """Result of comparing one output topic (or one quantity of it)."""

    name: str
    unit: str
    matched: int
    expected: int
    max_diff: float
    rms_diff: float
    max_tol: float
    rms_tol: float
    min_match_fraction: float = 0.5
    note: str = ''
    exact_tol: float | None = None  # with min_exact_fraction: "equal" pairs must dominate
    exact_fraction: float = 1.0
    min_exact_fraction: float = 0.0

    @property
    def match_fraction(self) -> float:
        return self.matched / self.expected if self.expected else 0.0

    @property
    def passed(self) -> bool:
        return (
            self.matched > 0
            and self.match_fraction >= self.min_match_fraction
            and self.max_diff <= self.max_tol
            and self.rms_diff <= self.rms_tol
            and self.exact_fraction >= self.min_exact_fraction
        )

    def line(self) -> str:
        verdict = 'PASS' if self.passed else 'FAIL'
        return (
            f'{verdict} {self.name:34s} matched {self.matched:5d}/{self.expected:<5d} '
            f'max {self.max_diff:.3e} (<= {self.max_tol:.1e}) '
            f'rms {self.rms_diff:.3e} (<= {self.rms_tol:.1e}) {self.unit}'
            + (
                f' equal (<= {self.exact_tol:.0e}) {100 * self.exact_fraction:.1f}%'
                f' (>= {100 * self.min_exact_fraction:.0f}%)'
                if self.exact_tol is not None
                else ''
            )
            + f' {self.note}'
        )


@dataclass
class ReplayReport:
    bag: Path
    replay_bag: Path
    nodes: tuple[str, ...]
    played: int
    comparisons: dict[str, TopicComparison] = field(default_factory=dict)
    recorded_counts: dict[str, int] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return bool(self.comparisons) and all(c.passed for c in self.comparisons.values())

    def failures(self) -> list[str]:
        return [name for name, c in self.comparisons.items() if not c.passed]

    def summary(self) -> str:
        head = (
            f'replay of {self.bag} with {", ".join(self.nodes)}: {self.played} messages played, '
            f'outputs {self.recorded_counts} -> {"PASS" if self.passed else "FAIL"}'
        )
        return '\n'.join([head, *(c.line() for c in self.comparisons.values())])


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _stats(diffs: Sequence[float]) -> tuple[float, float]:
    if not diffs:
        return math.inf, math.inf
    arr = np.asarray(diffs, dtype=np.float64)
    return float(np.max(arr)), float(np.sqrt(np.mean(arr * arr)))


# ---------------------------------------------------------------------------------- comparisons
def compare_arm_state(
    recorded: Sequence[Any],
    replayed: Sequence[Any],
    sample_stamps: set[int],
    tol: Tolerances,
) -> list[TopicComparison]:
    """/arm/state messages matched by header stamp (only sample-stamped recorded ones)."""
    samples = np.array(sorted(sample_stamps), dtype=np.int64)

    def from_sample(stamp: int) -> bool:
        k = int(np.searchsorted(samples, stamp))
        near = [abs(int(samples[i]) - stamp) for i in (k - 1, k) if 0 <= i < samples.size]
        return bool(near) and min(near) <= STAMP_SLACK_NS

    rec = {_stamp_ns(m.header.stamp): m for m in recorded if from_sample(_stamp_ns(m.header.stamp))}
    rep = {_stamp_ns(m.header.stamp): m for m in replayed}
    common = sorted(set(rec) & set(rep))
    dpos, dvel = [], []
    for stamp in common:
        a, b = rec[stamp], rep[stamp]
        dpos.append(float(np.max(np.abs(np.subtract(a.position, b.position)))))
        dvel.append(float(np.max(np.abs(np.subtract(a.velocity, b.velocity)))))
    out = []
    for name, unit, diffs, max_tol, rms_tol in (
        ('/arm/state position', 'rad', dpos, tol.arm_position_rad, tol.arm_position_rms_rad),
        ('/arm/state velocity', 'rad/s', dvel, tol.arm_velocity_rad_s, tol.arm_velocity_rms_rad_s),
    ):
        worst, rms = _stats(diffs)
        equal = sum(1 for d in diffs if d <= tol.arm_equal) / len(diffs) if diffs else 0.0
        out.append(
            TopicComparison(
                name,
                unit,
                len(common),
                len(rec),
                worst,
                rms,
                max_tol,
                rms_tol,
                tol.min_match_fraction,
                'matched by stamp',
                exact_tol=tol.arm_equal,
                exact_fraction=equal,
                min_exact_fraction=tol.min_equal_fraction,
            )
        )
    return out


def compare_odometry(
    recorded: Sequence[Any], replayed: Sequence[Any], start_ns: int, tol: Tolerances
) -> list[TopicComparison]:
    """/obstacles/odom per obstacle id at matching times (recorded extrapolated to replayed)."""
    window_ns = 20_000_000  # nearest recorded estimate within 20 ms (2 periods at 100 Hz)
    skip_ns = start_ns + round(tol.skip_s * 1e9)
    ids = sorted({m.child_frame_id for m in recorded})
    dpos: list[float] = []
    dvel: list[float] = []
    expected = 0
    for obstacle_id in ids:
        rec = [m for m in recorded if m.child_frame_id == obstacle_id]
        rec_t = np.array([_stamp_ns(m.header.stamp) for m in rec], dtype=np.int64)
        order = np.argsort(rec_t)
        rec_t = rec_t[order]
        rec = [rec[i] for i in order]
        rep = [m for m in replayed if m.child_frame_id == obstacle_id]
        expected += sum(1 for t in rec_t if t >= skip_ns)
        for m in rep:
            t = _stamp_ns(m.header.stamp)
            if t < skip_ns or rec_t.size == 0:
                continue
            k = int(np.searchsorted(rec_t, t))
            best = min(
                (i for i in (k - 1, k) if 0 <= i < rec_t.size), key=lambda i: abs(rec_t[i] - t)
            )
            dt_ns = int(t - rec_t[best])
            if abs(dt_ns) > window_ns:
                continue
            r = rec[best]
            p_rec = np.array(
                [r.pose.pose.position.x, r.pose.pose.position.y, r.pose.pose.position.z]
            )
            v_rec = np.array(
                [r.twist.twist.linear.x, r.twist.twist.linear.y, r.twist.twist.linear.z]
            )
            p_rep = np.array(
                [m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
            )
            v_rep = np.array(
                [m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z]
            )
            dpos.append(float(np.linalg.norm(p_rep - (p_rec + v_rec * dt_ns * 1e-9))))
            dvel.append(float(np.linalg.norm(v_rep - v_rec)))
    out = []
    for name, unit, diffs, max_tol, rms_tol in (
        ('/obstacles/odom position', 'm', dpos, tol.odom_position_m, tol.odom_position_rms_m),
        ('/obstacles/odom velocity', 'm/s', dvel, tol.odom_velocity_m_s, tol.odom_velocity_rms_m_s),
    ):
        worst, rms = _stats(diffs)
        out.append(
            TopicComparison(
                name,
                unit,
                len(diffs),
                expected,
                worst,
                rms,
                max_tol,
                rms_tol,
                tol.min_match_fraction,
                f'ids {ids}',
            )
        )
    return out


def _plan_arrays(message: Any) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    names = list(message.joint_names)
    order = [names.index(n) for n in ('bend_x', 'bend_y')]
    t0 = _stamp_ns(message.header.stamp)
    times = np.array(
        [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in message.points]
    )
    u = np.array([[p.positions[i] for i in order] for p in message.points])
    du = np.array([[p.velocities[i] for i in order] for p in message.points])
    return t0, times, u, du


def compare_references(
    recorded: Sequence[Any], replayed: Sequence[Any], start_ns: int, tol: Tolerances
) -> TopicComparison:
    """Each replayed plan against the recorded plan nearest in time, at common horizon times."""
    from contiro_control.controller import SampledReference

    half_period_ns = 25_000_000  # 20 Hz replanning
    skip_ns = start_ns + round(tol.skip_s * 1e9)
    rec = sorted((_plan_arrays(m) for m in recorded if m.points), key=lambda p: p[0])
    rec_t = np.array([p[0] for p in rec], dtype=np.int64)
    diffs: list[float] = []
    matched = 0
    for message in replayed:
        if not message.points:
            continue
        t0, times, u, du = _plan_arrays(message)
        if t0 < skip_ns or rec_t.size == 0:
            continue
        k = int(np.searchsorted(rec_t, t0))
        best = min((i for i in (k - 1, k) if 0 <= i < rec_t.size), key=lambda i: abs(rec_t[i] - t0))
        if abs(int(rec_t[best]) - t0) > half_period_ns:
            continue
        r0, r_times, r_u, r_du = rec[best]
        # absolute times relative to the replayed stamp [s]
        a_times = times
        b_times = r_times + (r0 - t0) * 1e-9
        lo, hi = max(a_times[0], b_times[0]), min(a_times[-1], b_times[-1])
        if hi <= lo:
            continue
        grid = np.linspace(lo, min(hi, lo + tol.reference_horizon_s), 11)
        a = SampledReference(a_times, u, du)
        b = SampledReference(b_times, r_u, r_du)
        worst = max(float(np.max(np.abs(a.sample(t)[0] - b.sample(t)[0]))) for t in grid)
        diffs.append(worst)
        matched += 1
    expected = int(np.sum(rec_t >= skip_ns))
    worst, rms = _stats(diffs)
    return TopicComparison(
        '/planner/reference',
        'rad',
        matched,
        expected,
        worst,
        rms,
        tol.reference_rad,
        tol.reference_rms_rad,
        tol.min_match_fraction,
        'common horizon times',
    )


def compare_commands(
    recorded: Sequence[Any], replayed: Sequence[Any], start_ns: int, tol: Tolerances
) -> TopicComparison:
    """Replayed servo commands against the recorded ones interpolated to the same stamps."""
    gap_ns = 15_000_000  # interpolate only between recorded commands at most 15 ms from t
    skip_ns = start_ns + round(tol.skip_s * 1e9)

    def table(messages: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
        rows = sorted(
            (_stamp_ns(m.header.stamp), list(m.position)) for m in messages if len(m.position) == 4
        )
        if not rows:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 4))
        return np.array([r[0] for r in rows], dtype=np.int64), np.array([r[1] for r in rows])

    rec_t, rec_q = table(recorded)
    rep_t, rep_q = table(replayed)
    diffs: list[float] = []
    until_ns = start_ns + round(tol.command_until_s * 1e9)
    for t, q in zip(rep_t, rep_q, strict=True):
        if t < skip_ns or t > until_ns or rec_t.size < 2:
            continue
        k = int(np.searchsorted(rec_t, t))
        if k == 0 or k >= rec_t.size:
            continue
        if t - rec_t[k - 1] > gap_ns or rec_t[k] - t > gap_ns:
            continue
        w = float(t - rec_t[k - 1]) / float(rec_t[k] - rec_t[k - 1])
        q_rec = (1.0 - w) * rec_q[k - 1] + w * rec_q[k]
        diffs.append(float(np.max(np.abs(q - q_rec))))
    expected = int(np.sum((rec_t >= skip_ns) & (rec_t <= until_ns)))
    worst, rms = _stats(diffs)
    return TopicComparison(
        '/servo/command position',
        'rad',
        len(diffs),
        expected,
        worst,
        rms,
        tol.command_rad,
        tol.command_rms_rad,
        tol.min_match_fraction,
        'interpolated at replayed stamps',
    )


def compare_bags(
    recorded_bag: str | Path,
    replay_bag: str | Path,
    outputs: Iterable[str],
    tol: Tolerances,
) -> dict[str, TopicComparison]:
    """Compare the ``outputs`` of ``replay_bag`` with those of ``recorded_bag``."""
    from contiro_bringup.bag import read_messages

    outputs = tuple(outputs)
    original = read_messages(recorded_bag)
    replay = read_messages(replay_bag, outputs)
    start_ns = min(t for _, t, _ in original)

    def of(messages: list[tuple[str, int, Any]], topic: str) -> list[Any]:
        return [m for name, _, m in messages if name == topic]

    results: list[TopicComparison] = []
    if '/arm/state' in outputs:
        stamps = {
            _stamp_ns(m.header.stamp)
            for name, _, m in original
            if name in ('/servo/joint_states', '/encoders/joint_states')
        }
        results += compare_arm_state(
            of(original, '/arm/state'), of(replay, '/arm/state'), stamps, tol
        )
    if '/obstacles/odom' in outputs:
        results += compare_odometry(
            of(original, '/obstacles/odom'), of(replay, '/obstacles/odom'), start_ns, tol
        )
    if '/planner/reference' in outputs:
        results.append(
            compare_references(
                of(original, '/planner/reference'), of(replay, '/planner/reference'), start_ns, tol
            )
        )
    if '/servo/command' in outputs:
        results.append(
            compare_commands(
                of(original, '/servo/command'), of(replay, '/servo/command'), start_ns, tol
            )
        )
    return {c.name: c for c in results}


# ---------------------------------------------------------------------------------- replay
def node_topics(nodes: Iterable[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(played inputs, compared outputs) of a node set: inputs the set does not produce."""
    chosen = tuple(nodes)
    unknown = [n for n in chosen if n not in NODE_IO]
    if unknown or not chosen:
        raise ValueError(f'nodes must be a non-empty subset of {sorted(NODE_IO)}, got {chosen}')
    outputs = tuple(t for n in chosen for t in NODE_IO[n][1])
    inputs = tuple(sorted({t for n in chosen for t in NODE_IO[n][0]} - set(outputs)))
    return inputs, outputs


def _prime_clock(node: Any, start_ns: int, subscribers: int, timeout_s: float = 10.0) -> None:
    """Put every node on the bag's clock before its first message arrives.

    Without it a node can take its first input before its first /clock (its sim time still 0):
    the replanner would then anchor its task at t = 0 and start it at once, the controller
    would see its first state as stale. /clock (best effort, depth 1) is repeated for a while.
    """
    from rosgraph_msgs.msg import Clock

    publisher = node.create_publisher(Clock, '/clock', 10)
    deadline = time.monotonic() + timeout_s
    while publisher.get_subscription_count() < subscribers and time.monotonic() < deadline:
        time.sleep(0.02)
    message = Clock()
    message.clock.sec, message.clock.nanosec = divmod(start_ns - 1_000_000, 1_000_000_000)
    for _ in range(10):
        publisher.publish(message)
        time.sleep(0.05)
    node.destroy_publisher(publisher)


def replay_regression(
    bag: str | Path,
    nodes: Sequence[str] = DEFAULT_NODES,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    tolerances: Tolerances | None = None,
    work_dir: str | Path | None = None,
    graph: str = 'sim_topics',
    ready_timeout_s: float = 60.0,
    settle_s: float = 0.5,
    rate: float = 0.5,
    duration_s: float | None = None,
) -> ReplayReport:
    """Replay ``bag``'s inputs into ``nodes`` (real processes, sim time) and compare outputs.

    ``overrides``: extra parameters per node (``{'observer': {'arm.lipschitz_bound_rad_s2':
    50.0}}``). The replayed outputs are written to ``work_dir``/replay_bag (a temporary
    directory by default, kept for inspection) and the node logs to ``work_dir``/logs. Raises
    NodeDied if a node exits during the replay.

    ``rate``: playback speed. The nodes run on the bag's time, so the rate changes no result
    in principle, only how much CPU time each node has per simulated second: at 1.0 on a
    loaded 2-core machine the observer loses best-effort sensor samples (its state then
    differs until its differentiator re-converges), hence 0.5 by default. ``duration_s``:
    replay only the first seconds of the bag (a window copy in ``work_dir``).
    """
    from contiro_bringup.bag import BagPlayer, BagRecorder, bag_info
    from contiro_bringup.launcher import Graph, GraphRunner, load_graph

    bag = Path(bag)
    tol = tolerances or Tolerances()
    inputs, outputs = node_topics(nodes)
    available = set(bag_info(bag)['topics'])
    missing = [t for t in (*inputs, *outputs) if t not in available]
    if missing:
        raise ValueError(f'{bag}: topics {missing} needed to replay {tuple(nodes)} are not in it')
    full = load_graph(graph)
    sub = Graph(f'{full.name}_replay', tuple(full.node(n) for n in nodes))
    params: dict[str, dict[str, Any]] = {n: {'use_sim_time': True} for n in nodes}
    for name, values in (overrides or {}).items():
        if name not in params:
            raise ValueError(f'override for {name!r}, which is not replayed ({tuple(nodes)})')
        params[name].update(values)
    work = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp('-contiro-replay'))
    work.mkdir(parents=True, exist_ok=True)
    if duration_s is not None:
        start_ns = int(bag_info(bag)['start_ns'])
        window = work / 'input_window'
        write_window(bag, window, start_ns, start_ns + round(duration_s * 1e9))
        bag = window
    output_bag = work / 'replay_bag'
    runner = GraphRunner(sub, work / 'logs', overrides=params)
    recorder = None
    player = None
    played = 0
    counts: dict[str, int] = {}
    try:
        runner.start()
        runner.wait_ready(ready_timeout_s)
        recorder = BagRecorder(output_bag, topics=outputs, node_name='contiro_replay_recorder')
        deadline = time.monotonic() + 20.0
        while set(recorder.counts) != set(outputs):
            runner.check_alive()
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f'replay recorder never saw {set(outputs) - set(recorder.counts)}'
                )
            time.sleep(0.05)
        player = BagPlayer(
            bag, rate=rate, topics=inputs, publish_clock=True, node_name='contiro_replay_player'
        )
        _prime_clock(player.node, int(bag_info(bag)['start_ns']), len(nodes))
        played = player.play(
            should_stop=lambda: not all(p.is_running() for p in runner.processes.values()),
            wait_for_subscribers_s=15.0,
        )
        runner.check_alive()
        time.sleep(settle_s)
    finally:
        if player is not None:
            player.close()
        if recorder is not None:
            counts = recorder.close()
        runner.stop()
    report = ReplayReport(bag, output_bag, tuple(nodes), played, recorded_counts=counts)
    report.comparisons = compare_bags(bag, output_bag, outputs, tol)
    return report
