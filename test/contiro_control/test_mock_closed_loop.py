"""ADO-RITSMC in closed loop with the mock plant (ROS-free), and the helpers of that loop.

The loop is the controller node's actuation path without ROS: 100 Hz, measured ``u, du``
(plant truth) through the 15 Hz measurement low-pass (``Biquad``), tip IMU specific force to the
vibration term, servos in position mode (``allocation.servo_commands``), plant at 1 kHz with
the flexible mode on (docs/control.md Sec. 11).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_control.allocation import TensionAllocator, servo_commands
from contiro_control.controller import Biquad, SampledReference, StateFilter
from contiro_control.ritsmc import AdoRitsmcController, RitsmcGains
from contiro_mock_hardware.plant import Plant, PlantConfig
from contiro_model.cables import cable_length_changes
from contiro_model.kinematics import tip_position
from contiro_model.references import v_trajectory
from contiro_model.rig import load_rig

RIG = load_rig()
H = 0.01


# ----------------------------------------------------------------------------- helpers
def test_lowpass_passes_dc_and_rejects_the_high_coupled_mode() -> None:
    f = Biquad.lowpass(15.0, 100.0, 1)
    assert abs(f.gain(0.0, 100.0)) == pytest.approx(1.0)
    assert abs(f.gain(15.0, 100.0)) == pytest.approx(1.0 / math.sqrt(2.0))
    assert abs(f.gain(5.0, 100.0)) > 0.99
    assert abs(f.gain(33.0, 100.0)) < 0.1
    # time domain: a 33 Hz sine is attenuated like the frequency response says
    t = np.arange(400) * H
    y = np.array([f.apply([v])[0] for v in np.sin(2 * math.pi * 33.0 * t)])
    assert np.max(np.abs(y[200:])) == pytest.approx(abs(f.gain(33.0, 100.0)), rel=0.05)


def test_notch_has_a_zero_at_its_centre_and_filters_start_without_transient() -> None:
    f = Biquad.notch(34.0, 100.0, 2, q=1.0)
    assert abs(f.gain(34.0, 100.0)) < 1e-9
    assert abs(f.gain(0.0, 100.0)) == pytest.approx(1.0)
    g = Biquad.lowpass(15.0, 100.0, 2)
    g.reset([0.3, -0.2])
    for _ in range(5):
        np.testing.assert_allclose(g.apply([0.3, -0.2]), [0.3, -0.2], atol=1e-12)
    with pytest.raises(ValueError, match='frequency'):
        Biquad.lowpass(60.0, 100.0, 2)
    with pytest.raises(ValueError, match='q'):
        Biquad.notch(10.0, 100.0, 2, q=0.0)


@settings(max_examples=40, deadline=None)
@given(
    # steps <= 0.5 s and |c_k| <= 0.1 keep |u(t)| <= 0.1 (1 + 3 + 9 + 27) = 4 rad on t <= 3 s,
    # inside the 10 rad bending limit given to the reference below
    st.lists(st.floats(0.01, 0.5), min_size=2, max_size=6),
    st.lists(st.floats(-0.5, 0.5), min_size=12, max_size=12),
    st.floats(0.0, 1.0),
)
def test_sampled_reference_interpolates_a_cubic_exactly(
    steps: list[float], coeffs: list[float], frac: float
) -> None:
    c = np.asarray(coeffs[:8]).reshape(4, 2) * 0.2
    times = np.concatenate([[0.0], np.cumsum(steps)])

    def poly(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (
            c[0] + c[1] * t + c[2] * t**2 + c[3] * t**3,
            c[1] + 2 * c[2] * t + 3 * c[3] * t**2,
            2 * c[2] + 6 * c[3] * t,
        )

    u, du, _ = zip(*(poly(float(t)) for t in times), strict=True)
    ref = SampledReference(times, np.array(u), np.array(du), None, max_bending_rad=10.0)
    t = float(times[0] + frac * (times[-1] - times[0]))
    got = ref.sample(t)
    want = poly(t)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, atol=1e-9)


def test_sampled_reference_rejects_bad_input_and_holds_its_ends() -> None:
    with pytest.raises(ValueError, match='strictly increase'):
        SampledReference([0.0, 0.5, 0.5], np.zeros((3, 2)))
    with pytest.raises(ValueError, match='NaN'):
        SampledReference([0.0, 0.5], [[0.0, 0.0], [math.nan, 0.0]])
    with pytest.raises(ValueError, match='bending'):
        SampledReference([0.0], [[2.0, 0.0]], max_bending_rad=RIG.max_bending_rad)
    ref = SampledReference([1.0, 2.0], [[0.0, 0.0], [0.2, -0.1]])
    np.testing.assert_allclose(ref.sample(1.5)[0], [0.1, -0.05])
    np.testing.assert_allclose(ref.sample(1.5)[1], [0.2, -0.1])
    u, du, ddu = ref.sample(5.0)
    np.testing.assert_allclose(u, [0.2, -0.1])
    assert not np.any(du) and not np.any(ddu)


@settings(max_examples=30, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_position_commands_stretch_each_cable_to_its_tension(
    ux: float, uy: float, tx: float, ty: float
) -> None:
    u = np.array([ux, uy])
    tensions = TensionAllocator(RIG).allocate([tx, ty]).tensions_n
    q = servo_commands('position', u, tensions, RIG, installed_tension_n=RIG.cable_pretension_n)
    # the mock's cable law (docs/mock_hardware.md 1.2): T = k_c (r_p q + dl(u) + T_pre / k_c)
    k = RIG.cable_stiffness_n_per_m
    stretch = RIG.pulley_radius_m * q + cable_length_changes(u, RIG) + RIG.cable_pretension_n / k
    np.testing.assert_allclose(k * stretch, tensions, rtol=1e-9, atol=1e-6)
    torque = servo_commands('torque', u, tensions, RIG)
    np.testing.assert_allclose(torque, tensions * RIG.pulley_radius_m)
    with pytest.raises(ValueError, match='actuation'):
        servo_commands('velocity', u, tensions, RIG)


# ----------------------------------------------------------------------------- closed loop
def run_loop(
    plant: Plant, controller: AdoRitsmcController, reference, t_end_s: float, lead_s: float
) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
    """100 Hz loop; ``reference.sample(t - lead_s)``; returns per-sample records."""
    filt = StateFilter('lowpass', 15.0, 1.0 / math.sqrt(2.0), 1.0 / H)
    rec: dict[str, list[np.ndarray]] = {'tip_err': [], 'u_err': [], 'w': [], 'lat': []}
    for k in range(round(t_end_s / H)):
        t = k * H
        ur, dur, ddur = (np.asarray(v) for v in reference.sample(np.array(t - lead_s)))
        um, dum = filt.apply(plant.u, plant.du)
        if k == 0:
            controller.reset(um, dum)
        specific, _rate = plant.imu_reading()
        out = controller.step(t, um, dum, ur, dur, ddur, specific, H)
        q = servo_commands(
            'position', um, out.tensions_n, RIG, installed_tension_n=RIG.cable_pretension_n
        )
        for i in range(4):
            plant.set_servo_command(i, 'position', float(q[i]))
        plant.step(H)
        state = plant.state
        rec['tip_err'].append(state.tip_position_m - tip_position(ur, RIG.arm_length_m))
        rec['u_err'].append(state.u - ur)
        rec['w'].append(state.w)
        rec['lat'].append(state.imu_specific_force_m_s2[:2])
    return {key: np.asarray(v) for key, v in rec.items()}


class _Hold:
    def __init__(self, u: np.ndarray) -> None:
        self.u = u

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.u, np.zeros(2), np.zeros(2)


def test_holds_a_bent_pose_after_an_offset_start_without_limit_cycle() -> None:
    target = np.array([0.3, -0.2])
    plant = Plant(PlantConfig.from_rig(RIG), seed=3)
    plant.reset(u=target + np.array([0.05, 0.0]))
    rec = run_loop(
        plant, AdoRitsmcController(RIG, RitsmcGains.conservative()), _Hold(target), 3.0, 0.0
    )
    err = np.linalg.norm(rec['u_err'], axis=1)
    late = rec['u_err'][-100:]
    print(f'hold: final {err[-1]:.5f} rad, late p-p {np.ptp(late, axis=0)} rad')
    # converged: measured 0.03 mrad mean error over the last second (friction / quantisation)
    assert np.mean(err[-100:]) < 2e-3
    # no limit cycle: the defaults in torque mode or without the measurement low-pass oscillate
    # with 20-150 mrad peak-to-peak (4-5 Hz or 25-33 Hz); measured here < 1 mrad
    assert np.max(np.ptp(late, axis=0)) < 3e-3
    # the flexible mode excited by the 0.05 rad start decays (its own damping ratio is 0.03)
    assert np.max(np.abs(rec['w'][-100:])) < 0.5 * np.max(np.abs(rec['w']))


def test_tracks_the_v_path_with_the_flexible_mode_on() -> None:
    ref = v_trajectory(rig=RIG, leg_duration_s=2.5)
    lead, tail = 0.5, 1.0
    plant = Plant(PlantConfig.from_rig(RIG), seed=0)
    plant.reset(u=ref.sample(np.array(0.0))[0])
    controller = AdoRitsmcController(RIG, RitsmcGains.conservative())
    rec = run_loop(plant, controller, ref, lead + ref.duration_s + tail, lead)
    n0 = int(lead / H)
    tip = np.linalg.norm(rec['tip_err'][n0:], axis=1)
    rmse_mm = 1e3 * math.sqrt(float(np.mean(tip**2)))
    late = rec['u_err'][-50:]
    peak_g = float(np.max(np.linalg.norm(rec['lat'][n0:], axis=1))) / 9.80665
    print(
        f'V: tip rmse {rmse_mm:.2f} mm, max {1e3 * tip.max():.2f} mm, late p-p '
        f'{1e3 * np.max(np.ptp(late, axis=0)):.3f} mrad, peak lateral {peak_g:.2f} g'
    )
    # Tip RMSE bound: measured 4.3 mm here (2.5 s legs; 3.0 mm with 5 s legs). It contains the
    # static sag of the flexible mode under gravity (~4.6 mm at the end pose), which the nominal
    # two-DOF model (and so the controller) cannot see; the defaults in torque or position mode
    # give 50-175 mm (unstable), the conservative gains in torque mode 6-8 mm.
    assert rmse_mm < 6.5
    # no limit cycle at the end pose: measured 2.3 mrad p-p over the last 0.5 s (the mode excited
    # by the final stop still decaying); the unstable settings give 20-400 mrad
    assert np.max(np.ptp(late, axis=0)) < 5e-3, 'no limit cycle at the end pose'
