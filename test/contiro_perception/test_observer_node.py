"""observer_node as a real process against mock_hardware_node (topic interface).

Tracking test (per estimator kind): the mock and one observer (config/observer.yaml with the
obstacle list taken from config/mock_hardware.yaml) while the arm is driven by a slow rotating
servo-torque pattern (|u| ~ 0.25 rad, |du| <~ 0.5 rad/s). Compared with the mock's ground truth
at the observer's stamps (both stamp with the system clock). On a loaded 2-core machine the
mock's timers and physics thread stall by tens of ms (seen: 0.1 s gaps in /mock/arm_state with a
0.03 rad jump of the plant), so positions are compared with the truth over a +-30 ms tube
(``_tube_error``) and the bounds are on percentiles and RMS, with loose maxima as gross checks.
Stalls (gaps > 0.1 s in the truth or the output) are masked out precisely and the drive goes on
(up to 45 s) until enough unstalled data is in; if it never is, the test FAILS with the gaps it
saw (case 11 of issue 13: a stalled live stream is a failure, not a skip).

* /arm/state: p99 < 0.02 rad, RMS < 0.01 rad, max < 0.1 rad. The encoders measure the true
  bending quantised to 2 pi / 4096 = 1.5 mrad (pulley radius = cable-hole radius, so 1.5 mrad of
  u) and the estimate is published at the sample's stamp: ~1 mrad RMS on an idle machine. The
  rate comes from the arm STO (L = 20 rad/s^2 on 1.5 mrad steps, noise ~sqrt(L eps) ~ 0.17 rad/s
  before its averaging): RMS < 0.15 rad/s, finite.
* obstacles (camera 30 Hz, 2 mm sigma; the slider reverses instantaneously every 5 s), outside
  [-0.05, +1.5] s around a reversal: position p99 < 1.5 cm (the camera noise is 2 mm and the
  rail projection removes the off-rail part); velocity RMS < 2 cm/s and p95 < 4 cm/s for the
  slider ("a few cm/s": the STO's noise floor is ~sqrt(L eps) = 2.4 cm/s peak with L = 0.3
  m/s^2, the KF's steady-state sigma with q = 1e-3 is ~1.5 cm/s), RMS < 1 cm/s and p95 < 2 cm/s
  for the static post (its velocity converges to ~0). Including the reversals the position
  error is a few cm (the STO turns at 1.1 L; KF/STO re-initialise after 5 gated samples;
  seen up to 15 cm when the camera stream starves), checked only grossly (< 25 cm).
  Covariances positive definite, everything finite, /obstacles/odom >= 20 Hz per obstacle
  (the topic contract, from the probe's receive times).

Bad-input test: the observer alone; the probe publishes encoder states, camera points and sonar
ranges (the slider's rail moved above the straight arm so the sonar sees it) plus NaN / +-inf /
stale / future / out-of-order / out-of-gate / unknown-id / wrong-frame input, and checks that
every rejection is counted on /diagnostics, the estimate stays on the good data, the output stays
finite and the covariance grows while only bad input arrives.
"""

from __future__ import annotations

import importlib.util
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG = CONFIG / 'rig.yaml'
MOCK = CONFIG / 'mock_hardware.yaml'
OBSERVER = CONFIG / 'observer.yaml'
KINDS = ('super_twisting', 'kalman', 'finite_difference')

ARM_POS_MAX_RAD = 0.1  # gross check only: a starved mock jumps its plant (see docstring)
ARM_POS_P99_RAD = 0.02
ARM_POS_RMS_RAD = 0.01
ARM_VEL_RMS_RAD_S = 0.15
OBST_POS_P99_M = 0.015
OBST_POS_MAX_ALL_M = 0.25  # gross check, including reversals (infinite acceleration)
SLIDER_VEL_P95_M_S = 0.04
SLIDER_VEL_RMS_M_S = 0.02
STATIC_VEL_P95_M_S = 0.02
STATIC_VEL_RMS_M_S = 0.01
TUBE_S = 0.03
STALL_S = 0.1  # 10 missed 100 Hz samples
STALL_RECOVER_S = 0.5
MIN_SAMPLES = 400
REVERSAL_SETTLE_S = 1.5
DRIVE_S = 8.0
MAX_DRIVE_S = 45.0  # keep driving until enough unstalled data (a loaded machine stalls)


def _stamp_s(message: object) -> float:
    stamp = message.header.stamp  # type: ignore[attr-defined]
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _observer_params(tmp_path: Path, name: str) -> Path:
    """config/observer.yaml with its node key renamed (one YAML per observer process)."""
    text = OBSERVER.read_text(encoding='utf-8')
    assert '\nobserver:\n' in text
    path = tmp_path / f'{name}.yaml'
    path.write_text(text.replace('\nobserver:\n', f'\n{name}:\n'), encoding='utf-8')
    return path


def scenario_parameters() -> dict[str, object]:
    """Observer obstacle parameters for the scenario in config/mock_hardware.yaml.

    The test passes these on top of config/observer.yaml so it follows scenario edits;
    ``test_config_matches_mock_scenario`` checks that the YAML itself is in step.
    """
    import yaml

    doc = yaml.safe_load(MOCK.read_text(encoding='utf-8'))
    sc = doc['mock_hardware']['ros__parameters']['scenario']
    n_static, n_slider = len(sc['static_ids']), len(sc['slider_ids'])
    values = [float(v) for v in sc['slider_values']]
    rails = [x for k in range(n_slider) for x in values[11 * k : 11 * k + 6]]
    slider_radius = 0.05 / 2.0  # the mock's ball: rig.static_obstacle_diameter_m
    return {
        'obstacles.ids': list(sc['static_ids']) + list(sc['slider_ids']),
        'obstacles.kinds': list(sc['static_kinds']) + ['sphere'] * n_slider,
        'obstacles.radii_m': [0.5 * float(d) for d in sc['static_diameters_m']]
        + [slider_radius] * n_slider,
        'obstacles.dynamic': [False] * n_static + [True] * n_slider,
        'obstacles.rail_values': rails,
    }


def test_config_matches_mock_scenario() -> None:
    import yaml

    doc = yaml.safe_load(OBSERVER.read_text(encoding='utf-8'))
    params = doc['observer']['ros__parameters']
    for key, value in scenario_parameters().items():
        group, name = key.split('.')
        assert params[group][name] == pytest.approx(value), f'config/observer.yaml {key}'


def _servo_torques(t_s: float) -> list[float]:
    """Rotating torque pattern: tau = sum_i e_i b_i = 0.4 [cos wt, sin wt] N m (u ~ 0.25 rad)."""
    w = 2.0 * math.pi / 4.0
    return [
        0.3 + 0.2 * math.cos(w * t_s - beta)
        for beta in (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)
    ]


def _all_finite(values: object) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=np.float64))))


@pytest.mark.ros
@pytest.mark.parametrize('kind', KINDS)
def test_observer_tracks_mock_ground_truth(launcher, probe, tmp_path: Path, kind: str) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    truth_arm = probe.record('/mock/arm_state', JointState)
    truth_obs = probe.record('/mock/obstacles', Odometry)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    arm = probe.record('/arm/state', JointState)
    odom = probe.record('/obstacles/odom', Odometry)
    launcher.start(
        'mock_hardware',
        'mock_hardware_node',
        (RIG, MOCK),
        {'interface': 'topics', 'device_dir': str(tmp_path / 'dev')},
    )
    launcher.start(
        'observer', 'observer_node', (RIG, OBSERVER), {'estimator': kind, **scenario_parameters()}
    )
    assert wait_until(lambda: odom.count() > 20 and arm.count() > 20, timeout_s=30.0), (
        'the observer must publish /arm/state and /obstacles/odom'
    )
    command = probe.publisher('/servo/command', JointState)
    names = ['servo_0', 'servo_1', 'servo_2', 'servo_3']
    start = time.monotonic()
    next_check = start
    # Drive for DRIVE_S and until the record holds a slider reversal with settled time after it
    # (the slider reverses every 5 s of mock time; a loaded machine slows the streams down).
    while time.monotonic() - start < MAX_DRIVE_S:
        command.publish(JointState(name=names, effort=_servo_torques(time.monotonic() - start)))
        time.sleep(0.02)
        if time.monotonic() - start > DRIVE_S and time.monotonic() > next_check:
            next_check = time.monotonic() + 1.0
            if _settled_after_reversal(truth_obs) and _enough_data(arm, odom, truth_arm, truth_obs):
                break
    if not (_settled_after_reversal(truth_obs) and _enough_data(arm, odom, truth_arm, truth_obs)):
        stamps = {
            name: np.array([_stamp_s(m) for m in rec.snapshot()[0]])
            for name, rec in (
                ('/mock/arm_state', truth_arm),
                ('/arm/state', arm),
                ('/mock/obstacles', truth_obs),
                ('/obstacles/odom', odom),
            )
        }
        pytest.fail(
            f'{MAX_DRIVE_S} s of driving did not give {MIN_SAMPLES} unstalled samples per stream '
            'and a settled slider reversal: the live streams stalled (not skipped: a stall is a '
            'failure); ' + _stall_report(stamps)
        )
    r = _arm_errors(arm, truth_arm)
    r.update(_obstacle_errors(odom, truth_obs))
    report = f'{kind} ({time.monotonic() - start:.1f} s): ' + ', '.join(
        f'{n}={x:.4f}' for n, x in r.items()
    )
    values = _diagnostic_values(diagnostics)
    report += '\nDIAG ' + ', '.join(f'{k}={v}' for k, v in sorted(values.items()))
    print('\n' + report)
    assert r['arm_max_rad'] < ARM_POS_MAX_RAD, report
    assert r['arm_p99_rad'] < ARM_POS_P99_RAD, report
    assert r['arm_rms_rad'] < ARM_POS_RMS_RAD, report
    assert r['arm_vel_rms_rad_s'] < ARM_VEL_RMS_RAD_S, report
    for obstacle_id in ('static_0', 'slider_0'):
        assert r[obstacle_id + '_pos_p99_m'] < OBST_POS_P99_M, report
        assert r[obstacle_id + '_pos_max_all_m'] < OBST_POS_MAX_ALL_M, report
        assert r[obstacle_id + '_rate_hz'] >= 20.0, report
    assert r['slider_0_vel_p95_m_s'] < SLIDER_VEL_P95_M_S, report
    assert r['slider_0_vel_rms_m_s'] < SLIDER_VEL_RMS_M_S, report
    assert r['static_0_vel_p95_m_s'] < STATIC_VEL_P95_M_S, report
    assert r['static_0_vel_rms_m_s'] < STATIC_VEL_RMS_M_S, report


def _enough_data(arm, odom, truth_arm, truth_obs) -> bool:  # type: ignore[no-untyped-def]
    """At least MIN_SAMPLES arm states and settled estimates per obstacle outside stalls."""
    tt = np.array([_stamp_s(m) for m in truth_arm.snapshot()[0]])
    ta = np.array([_stamp_s(m) for m in arm.snapshot()[0]])
    if min(tt.size, ta.size) < MIN_SAMPLES:
        return False
    if _unstalled(ta, [tt, ta], recover_s=0.2).sum() < MIN_SAMPLES:
        return False
    flips = _slider_flips(truth_obs)
    odom_messages = odom.snapshot()[0]
    truth_messages = truth_obs.snapshot()[0]
    for obstacle_id in ('static_0', 'slider_0'):
        to = np.array([_stamp_s(m) for m in odom_messages if m.child_frame_id == obstacle_id])
        tr = np.array([_stamp_s(m) for m in truth_messages if m.child_frame_id == obstacle_id])
        if min(to.size, tr.size) < MIN_SAMPLES:
            return False
        ok = (to > to[0] + 2.0) & _unstalled(to, [tr, to], recover_s=STALL_RECOVER_S)
        for flip in flips:
            ok &= ~((to >= flip - 0.05) & (to < flip + REVERSAL_SETTLE_S))
        if ok.sum() < MIN_SAMPLES:
            return False
    return True


def _slider_flips(truth_obs) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Stamps [s] where the true slider velocity changes sign."""
    truth = [m for m in truth_obs.snapshot()[0] if m.child_frame_id == 'slider_0']
    if len(truth) < 2:
        return np.zeros(0)
    tt = np.array([_stamp_s(m) for m in truth])
    vy = np.array([m.twist.twist.linear.y for m in truth])
    flips: np.ndarray = tt[1:][vy[1:] * vy[:-1] < 0.0]
    return flips


def _settled_after_reversal(truth_obs) -> bool:  # type: ignore[no-untyped-def]
    last = truth_obs.last()
    flips = _slider_flips(truth_obs)
    return bool(flips.size) and _stamp_s(last) > flips[-1] + REVERSAL_SETTLE_S + 1.0


def _arm_errors(arm, truth_arm) -> dict[str, float]:  # type: ignore[no-untyped-def]
    arm_truth, _ = truth_arm.snapshot()
    t_truth = np.array([_stamp_s(m) for m in arm_truth])
    u_truth = np.array([m.position[:2] for m in arm_truth])
    du_truth = np.array([m.velocity[:2] for m in arm_truth])
    assert np.max(np.abs(u_truth)) > 0.1, 'the torque pattern must bend the arm'
    messages, _ = arm.snapshot()
    t = np.array([_stamp_s(m) for m in messages])
    u = np.array([m.position for m in messages])
    du = np.array([m.velocity for m in messages])
    assert list(messages[-1].name) == ['bend_x', 'bend_y']
    assert _all_finite(u) and _all_finite(du), 'non-finite /arm/state'
    inside = (t > t_truth[0] + 1.0) & (t < t_truth[-1])
    healthy = _unstalled(t, [t_truth, t], recover_s=0.2)
    out_fraction = float(healthy[inside].mean())
    inside &= healthy
    if inside.sum() < 100:
        pytest.fail(
            'the live arm streams stalled most of the run (not skipped: a stall is a failure); '
            + _stall_report({'truth': t_truth, 'arm/state': t})
        )
    dref = np.stack([np.interp(t[inside], t_truth, du_truth[:, i]) for i in range(2)], axis=1)
    err = _tube_error(t[inside], u[inside], t_truth, u_truth)
    derr = np.linalg.norm(du[inside] - dref, axis=1)
    return {
        'arm_kept_fraction': out_fraction,
        'arm_max_rad': float(err.max()),
        'arm_p99_rad': float(np.percentile(err, 99)),
        'arm_rms_rad': math.sqrt(float(np.mean(err**2))),
        'arm_vel_rms_rad_s': math.sqrt(float(np.mean(derr**2))),
    }


def _stall_report(streams: dict[str, np.ndarray]) -> str:
    """Gaps > STALL_S per stream: how many, the longest, and the time they cover."""
    parts = []
    for name, stamps in streams.items():
        gaps = np.diff(np.sort(stamps))
        long = gaps[gaps > STALL_S]
        parts.append(
            f'{name}: {stamps.size} samples, {long.size} gaps > {STALL_S} s '
            f'(longest {gaps.max() if gaps.size else math.nan:.2f} s, {long.sum():.2f} s in all)'
        )
    return '; '.join(parts)


def _unstalled(t: np.ndarray, streams: list[np.ndarray], recover_s: float) -> np.ndarray:
    """Mask of ``t`` outside ``[gap start, gap end + recover_s]`` of every gap > STALL_S.

    A gap in the truth stream is the mock's process stalling (its plant then jumps); a gap in
    the observer's own output is the observer stalling. Neither is what the estimators are
    tested for, and on a shared 2-core machine both happen (seen: up to ~1 s).
    """
    ok = np.ones(t.size, dtype=bool)
    for stream in streams:
        stamps = np.sort(stream)
        for i in np.where(np.diff(stamps) > STALL_S)[0]:
            ok &= ~((t >= stamps[i]) & (t < stamps[i + 1] + recover_s))
    return ok


def _tube_error(t: np.ndarray, x: np.ndarray, tt: np.ndarray, xt: np.ndarray) -> np.ndarray:
    """Distance of each sample ``x[i]`` (at ``t[i]``) to the truth over ``t[i] +- TUBE_S``.

    The truth is interpolated at ``t[i]`` and its own samples inside the window are candidates
    too: the mock's timers and physics thread jitter by tens of ms on a loaded machine, so a
    pure interpolation would charge the observer for the mock's stalls.
    """
    ref = np.stack([np.interp(t, tt, xt[:, i]) for i in range(xt.shape[1])], axis=1)
    best = np.linalg.norm(x - ref, axis=1)
    lo = np.searchsorted(tt, t - TUBE_S)
    hi = np.searchsorted(tt, t + TUBE_S)
    for i in range(t.size):
        if hi[i] > lo[i]:
            d = np.linalg.norm(xt[lo[i] : hi[i]] - x[i], axis=1).min()
            best[i] = min(best[i], d)
    return best


def _xyz(vector) -> list[float]:  # type: ignore[no-untyped-def]
    return [vector.x, vector.y, vector.z]


def _obstacle_errors(odom, truth_obs) -> dict[str, float]:  # type: ignore[no-untyped-def]
    truth_by_id: dict[str, list] = {}
    for m in truth_obs.snapshot()[0]:
        truth_by_id.setdefault(m.child_frame_id, []).append(m)
    assert set(truth_by_id) == {'static_0', 'slider_0'}
    messages, receive = odom.snapshot()
    by_id: dict[str, list] = {}
    for m, rt in zip(messages, receive, strict=True):
        by_id.setdefault(m.child_frame_id, []).append((m, rt))
    assert set(by_id) == {'static_0', 'slider_0'}, f'ids {set(by_id)}'
    out: dict[str, float] = {}
    for obstacle_id, items in by_id.items():
        truth = truth_by_id[obstacle_id]
        tt = np.array([_stamp_s(m) for m in truth])
        pt = np.array([_xyz(m.pose.pose.position) for m in truth])
        vt = np.array([_xyz(m.twist.twist.linear) for m in truth])
        t = np.array([_stamp_s(m) for m, _ in items])
        p = np.array([_xyz(m.pose.pose.position) for m, _ in items])
        v = np.array([_xyz(m.twist.twist.linear) for m, _ in items])
        pc = np.array([np.reshape(m.pose.covariance, (6, 6)) for m, _ in items])
        vc = np.array([np.reshape(m.twist.covariance, (6, 6)) for m, _ in items])
        for name, arr in (('position', p), ('velocity', v), ('cov', pc), ('twist cov', vc)):
            assert _all_finite(arr), f'{obstacle_id}: non-finite {name}'
        assert np.all(np.linalg.eigvalsh(pc[:, :3, :3]) > 0.0), 'position cov must be PD'
        assert np.all(np.linalg.eigvalsh(vc[:, :3, :3]) > 0.0), 'velocity cov must be PD'
        rt = np.array([r for _, r in items])
        late = rt > rt[0] + 2.0
        out[obstacle_id + '_rate_hz'] = (late.sum() - 1) / (rt[late][-1] - rt[late][0])
        # after a 2 s start-up, inside the truth record
        inside = (t > t[0] + 2.0) & (t > tt[0]) & (t < tt[-1])
        healthy = _unstalled(t, [tt, t], recover_s=STALL_RECOVER_S)
        out[obstacle_id + '_kept_fraction'] = float(healthy[inside].mean())
        inside &= healthy
        ref_v = np.stack([np.interp(t[inside], tt, vt[:, i]) for i in range(3)], axis=1)
        perr = _tube_error(t[inside], p[inside], tt, pt)
        # slider reversals: where the true velocity flips; skip REVERSAL_SETTLE_S after each
        flips = _slider_flips(truth_obs)
        settled = np.ones(int(inside.sum()), dtype=bool)
        for flip in flips:
            settled &= ~((t[inside] >= flip - 0.05) & (t[inside] < flip + REVERSAL_SETTLE_S))
        verr = np.linalg.norm(v[inside] - ref_v, axis=1)[settled]
        if settled.sum() < 100:
            pytest.fail(
                f'the live {obstacle_id} streams stalled most of the run (not skipped: a stall '
                'is a failure); ' + _stall_report({'truth': tt, 'odom': t})
            )
        out[obstacle_id + '_pos_max_all_m'] = float(perr.max())
        perr = perr[settled]
        if obstacle_id == 'slider_0':
            assert flips.size >= 1, 'the record must contain a slider reversal'
        out[obstacle_id + '_pos_max_m'] = float(perr.max())
        out[obstacle_id + '_pos_p99_m'] = float(np.percentile(perr, 99))
        out[obstacle_id + '_pos_rms_m'] = math.sqrt(float(np.mean(perr**2)))
        out[obstacle_id + '_vel_max_m_s'] = float(verr.max())
        out[obstacle_id + '_vel_p95_m_s'] = float(np.percentile(verr, 95))
        out[obstacle_id + '_vel_rms_m_s'] = math.sqrt(float(np.mean(verr**2)))
    return out


def _diagnostic_values(recording) -> dict[str, str]:  # type: ignore[no-untyped-def]
    for array in reversed(recording.snapshot()[0]):
        for status in array.status:
            if status.hardware_id == 'observer':
                return {kv.key: kv.value for kv in status.values}
    return {}


@pytest.mark.ros
def test_observer_rejects_bad_input_and_stays_finite(launcher, probe) -> None:
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TransformStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState, Range

    from contiro_ros_common.conversions import obstacle_detection

    # Straight arm (encoders at zero): tip (0, 0, 0.6), sonar looking up +z. The slider's rail
    # is put above the tip so that a 0.275 m echo of the 25 mm ball puts its centre at z = 0.9.
    rail = [0.0, 0.0, 0.9, 0.0, 1.0, 0.0]
    parameters = {**scenario_parameters(), 'obstacles.rail_values': rail}
    launcher.start('observer', 'observer_node', (RIG, OBSERVER), parameters)
    odom = probe.record('/obstacles/odom', Odometry)
    arm = probe.record('/arm/state', JointState)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    enc = probe.publisher('/encoders/joint_states', JointState)
    cam = probe.publisher('/camera/obstacles', TransformStamped)
    rng_pub = probe.publisher('/tip/range', Range)
    topics = ['/encoders/joint_states', '/camera/obstacles', '/tip/range']
    assert wait_until(
        lambda: all(probe.node.count_subscribers(t) > 0 for t in topics), timeout_s=20.0
    ), 'the observer must subscribe to its inputs'
    clock = probe.node.get_clock()
    noise = np.random.default_rng(7)

    def now_s() -> float:
        return clock.now().nanoseconds * 1e-9

    def stamp(t_s: float) -> Time:
        sec = math.floor(t_s)
        return Time(sec=sec, nanosec=int((t_s - sec) * 1e9))

    def point(obstacle_id: str, xyz: tuple[float, float, float], t_s: float) -> TransformStamped:
        return obstacle_detection(stamp(t_s), obstacle_id, xyz)

    def sonar(value: float, t_s: float) -> Range:
        message = Range(radiation_type=Range.ULTRASOUND, field_of_view=0.2618)
        message.header.stamp = stamp(t_s)
        message.min_range, message.max_range, message.range = 0.02, 4.0, value
        message.variance = 9e-6
        return message

    slider = (0.0, 0.0, 0.9)
    static = (0.26, 0.0, 0.0)
    nan = math.nan
    bad_sonar = [nan, math.inf, -math.inf]
    expected = {
        'sonar_rejected_nonfinite',
        'sonar_rejected_no_return',
        'sonar_rejected_too_close',
        'sonar_rejected_stale',
        'camera_rejected_nonfinite',
        'camera_rejected_unknown_id',
        'camera_rejected_stale',
        'camera_rejected_future',
        'camera_rejected_out_of_order',
        'camera_rejected_gate',
        'camera_rejected_wrong_frame',
        'encoders_rejected_nonfinite',
        'sonar_accepted',
        'camera_accepted',
        'encoders_accepted',
    }

    def counted() -> list[str]:
        values = _diagnostic_values(diagnostics)
        return sorted(k for k in expected if int(values.get(k, '0')) < 1)

    deadline = time.monotonic() + 20.0
    k = 0
    while (counted() or k < 100) and time.monotonic() < deadline:
        t = now_s()
        enc.publish(
            JointState(
                header=JointState().header.__class__(stamp=stamp(t)),
                name=['enc_0', 'enc_1', 'enc_2', 'enc_3'],
                position=[0.0, 0.0, 0.0, 0.0],
            )
        )
        jitter = tuple(float(x) for x in noise.normal(0.0, 0.001, 3))
        cam.publish(point('slider_0', tuple(a + b for a, b in zip(slider, jitter, strict=True)), t))
        cam.publish(point('static_0', tuple(a + b for a, b in zip(static, jitter, strict=True)), t))
        if k % 3 == 0:
            # A device of its own, sampled 1 ms after the camera: the estimators take strictly
            # newer samples only, so a sonar sample stamped like the camera's is dropped as out
            # of order whenever the camera's is handled first (the EventsExecutor's order).
            rng_pub.publish(sonar(0.275 + 0.001 * float(noise.normal()), t + 0.001))
        if k % 10 == 5:  # one of each kind of bad input, isolated between good ones
            j = (k // 10) % 9
            if j == 0:
                cam.publish(point('slider_0', (nan, 0.0, 0.9), t))
            elif j == 1:
                cam.publish(point('nobody', slider, t))
            elif j == 2:
                cam.publish(point('slider_0', slider, t - 5.0))  # stale
            elif j == 3:
                cam.publish(point('slider_0', slider, t + 5.0))  # from the future
            elif j == 4:
                cam.publish(point('slider_0', slider, t - 0.05))  # older than the last one
            elif j == 5:
                cam.publish(point('slider_0', (0.0, 0.2, 0.9), t + 0.001))  # 20 cm jump: gate
            elif j == 7:
                wrong = point('slider_0', slider, t + 0.001)
                wrong.header.frame_id = 'tip'  # a camera on the arm: not usable without /tf
                cam.publish(wrong)
            elif j == 6:
                bad = JointState(name=['enc_0', 'enc_1', 'enc_2', 'enc_3'])
                bad.header.stamp = stamp(t)
                bad.position = [nan, 0.0, 0.0, 0.0]
                enc.publish(bad)
            else:
                rng_pub.publish(sonar(0.3, t - 5.0))  # stale
            rng_pub.publish(sonar(bad_sonar[(k // 10) % 3], t))
        k += 1
        time.sleep(0.02)
    assert not counted(), f'rejections not counted: {counted()}; {_diagnostic_values(diagnostics)}'

    def slider_messages() -> list:
        return [m for m in odom.snapshot()[0] if m.child_frame_id == 'slider_0']

    last = slider_messages()[-1]
    position = [last.pose.pose.position.x, last.pose.pose.position.y, last.pose.pose.position.z]
    assert np.allclose(position, slider, atol=0.01), f'slider estimate {position}'
    var_before = last.pose.covariance[7]

    # Only bad input for 1 s: the estimates coast, finite, with growing covariance.
    def coasted() -> bool:
        return slider_messages()[-1].pose.covariance[7] > 2.0 * var_before

    end = time.monotonic() + 10.0
    while not coasted() and time.monotonic() < end:
        t = now_s()
        cam.publish(point('slider_0', (nan, nan, nan), t))
        rng_pub.publish(sonar(nan, t))
        time.sleep(0.02)
    assert coasted(), 'coasting must grow the covariance'
    for m in odom.snapshot()[0]:
        values = list(m.pose.covariance) + list(m.twist.covariance)
        values += [m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
        values += [m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z]
        assert _all_finite(values), 'non-finite /obstacles/odom'
    for m in arm.snapshot()[0]:
        assert _all_finite(list(m.position) + list(m.velocity)), 'non-finite /arm/state'
    assert np.allclose(arm.last().position, [0.0, 0.0], atol=1e-6)
    values = _diagnostic_values(diagnostics)
    assert values['estimator'] == 'super_twisting'
    from contiro_ros_common import tf_broadcast

    has_tf2 = importlib.util.find_spec('tf2_msgs') is not None
    assert values['tf'] == (tf_broadcast.PUBLISHING if has_tf2 else tf_broadcast.NOT_INSTALLED)
    print('\n' + ', '.join(f'{k}={v}' for k, v in sorted(values.items()) if 'rejected' in k))


@pytest.mark.ros
def test_observer_sigint_logs_no_exception(launcher, probe) -> None:
    """SIGINT while the timers publish and inputs stream in: a clean exit, nothing logged.

    rclpy's signal handler shuts the context down between or during callbacks; a publish then
    fails ("publisher's context is invalid"), which the executor used to log as a FATAL
    exception in 'timers' callback. The timers run fast here to make that race likely.
    """
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import TransformStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from contiro_ros_common.conversions import obstacle_detection

    parameters = {**scenario_parameters(), 'publish_rate_hz': 500.0, 'markers_rate_hz': 100.0}
    node = launcher.start('observer', 'observer_node', (RIG, OBSERVER), parameters)
    odom = probe.record('/obstacles/odom', Odometry)
    enc = probe.publisher('/encoders/joint_states', JointState)
    cam = probe.publisher('/camera/obstacles', TransformStamped)
    assert wait_until(
        lambda: probe.node.count_subscribers('/encoders/joint_states') > 0, timeout_s=20.0
    ), 'the observer must subscribe to its inputs'
    clock = probe.node.get_clock()

    def stamp() -> Time:
        t = clock.now().nanoseconds * 1e-9
        sec = math.floor(t)
        return Time(sec=sec, nanosec=int((t - sec) * 1e9))

    def feed() -> None:
        message = JointState(name=['enc_0', 'enc_1', 'enc_2', 'enc_3'], position=[0.0] * 4)
        message.header.stamp = stamp()
        enc.publish(message)
        cam.publish(obstacle_detection(message.header.stamp, 'static_0', (0.26, 0.0, 0.0)))

    deadline = time.monotonic() + 20.0
    while odom.count() < 50 and time.monotonic() < deadline:
        feed()
        time.sleep(0.01)
    assert odom.count() >= 50, 'the observer must publish /obstacles/odom'
    node.signal(signal.SIGINT)
    end = time.monotonic() + 10.0
    while node.is_running() and time.monotonic() < end:
        feed()  # keep the subscriptions busy while it shuts down
        time.sleep(0.005)
    code = node.stop()
    output = node.output()
    assert code == 0, output[-3000:]
    for word in ('Exception', 'Traceback', 'FATAL'):
        assert word not in output, output[-3000:]


def test_quiet_on_shutdown_swallows_only_shutdown_failures() -> None:
    """The callback guard: skipped on a dead context, a failure swallowed only if the context
    went down meanwhile, re-raised otherwise."""
    from contiro_perception.observer_node import _quiet_on_shutdown

    class Context:
        def __init__(self) -> None:
            self.up = True

        def ok(self) -> bool:
            return self.up

    class FakeNode:
        def __init__(self) -> None:
            self.context = Context()
            self.calls = 0

        def publish_and_fail(self, shut_down: bool) -> None:
            self.calls += 1
            if shut_down:
                self.context.up = False  # SIGINT arrives during the callback
            raise RuntimeError("publisher's context is invalid")

    node = FakeNode()
    guarded = _quiet_on_shutdown(node.publish_and_fail)
    with pytest.raises(RuntimeError):
        guarded(False)  # a real failure while running: propagates
    guarded(True)  # the context went down meanwhile: quiet
    assert node.calls == 2
    guarded(False)  # the context is down: not even called
    assert node.calls == 2
