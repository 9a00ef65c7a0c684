"""The compiled plant step (contiro_mock_hardware.kernels) against the numpy plant (the oracle).

Both plants get the same configuration, seed, scenario and commands; the compiled one advances
several steps per kernel call where the numpy one steps one by one. Tolerances (absolute in
SI units plus relative, per value): single steps ``1e-12 + 1e-10 |x|`` on every state and
output (the same floating-point operations up to their order, ~1e-16 relative; the IMU's
specific force reaches 1e2 m/s^2 in a random state far from equilibrium); multi-second runs
``1e-9 + 1e-9 |x|``, which lets rounding differences grow through the ~2500 steps of the
lightly damped mode without hiding a wrong term (a model difference shows at 1e-4 or more
within a few steps). The IMU outputs use the ``ddq`` of the last step, ``(v+ - v) / dt``, so
their tolerances are ``1 / dt`` times those; that also covers ``kernels.imu`` taking ``dR/du``
analytically where the numpy plant takes central differences (h = 1e-6 rad: ~1e-10 relative).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_mock_hardware.disturbances import (
    ForceWindow,
    ImpulseEvent,
    ParameterPerturbation,
    PayloadStep,
    SinusoidalForce,
)
from contiro_mock_hardware.obstacles import SliderMotion
from contiro_mock_hardware.plant import Plant, PlantConfig
from contiro_model.cables import servo_angles_from_bending_vector
from contiro_model.rig import load_rig

RIG = load_rig()
SETTINGS = settings(derandomize=True, deadline=None, max_examples=60, database=None)
STEP_TOL = 1e-12
RUN_TOL = 1e-9
RTOL = {STEP_TOL: 1e-10, RUN_TOL: 1e-9}
IMU_SCALE = 1.0 / PlantConfig(RIG).dt_s


def _pair(seed: int = 0, **overrides: object) -> tuple[Plant, Plant]:
    config = PlantConfig.from_rig(RIG, **overrides)
    return Plant(config, seed=seed, compiled=False), Plant(config, seed=seed, compiled=True)


def _vector(plant: Plant) -> np.ndarray:
    """Every state and last-step output the two plants must agree on."""
    s = plant.state
    servos = s.servos
    return np.concatenate(
        [
            [s.time_s, s.payload_kg],
            s.u,
            s.du,
            s.w,
            s.dw,
            servos.angle_rad,
            servos.velocity_rad_s,
            servos.torque_nm,
            servos.temperature_degc,
            servos.error_flags,
            s.cable_tension_n,
            s.cable_tension_servo_n,
            s.cable_tension_tip_n,
            s.tip_force_n,
            s.disturbance_torque_nm,
            [s.min_clearance_m if math.isfinite(s.min_clearance_m) else 0.0],
        ]
    )


def _imu(plant: Plant) -> np.ndarray:
    s = plant.state
    return np.concatenate([s.imu_specific_force_m_s2, s.imu_angular_rate_rad_s])


def _assert_close(numpy_plant: Plant, compiled: Plant, tol: float) -> None:
    a, b = _vector(numpy_plant), _vector(compiled)
    assert np.all(np.isfinite(b))
    worst = int(np.argmax(np.abs(a - b)))
    assert np.allclose(a, b, rtol=RTOL[tol], atol=tol), (worst, a[worst], b[worst])
    assert numpy_plant.servo_state.mode == compiled.servo_state.mode
    # the IMU reads ddq = (v+ - v) / dt: its rounding differences are 1 / dt = 1e3 larger
    a, b = _imu(numpy_plant), _imu(compiled)
    assert np.allclose(a, b, rtol=RTOL[tol] * IMU_SCALE, atol=tol * IMU_SCALE), (a, b)


_MODES = st.sampled_from(['off', 'torque', 'position'])


@st.composite
def _start(draw: st.DrawFn) -> dict[str, object]:
    """A random state: bending incl. theta -> 0 and beyond the stop, rates, mode, servos."""
    kind = draw(st.sampled_from(['zero', 'tiny', 'random', 'stop']))
    if kind == 'zero':
        u = (0.0, 0.0)
    elif kind == 'tiny':
        u = (draw(st.floats(-1e-7, 1e-7)), draw(st.floats(-1e-7, 1e-7)))
    else:
        limit = RIG.max_bending_rad
        radius = draw(st.floats(0.0, limit)) if kind == 'random' else limit
        angle = draw(st.floats(0.0, 2.0 * math.pi))
        u = (radius * math.cos(angle), radius * math.sin(angle))
    rate = st.floats(-2.0, 2.0)
    du = (draw(rate), draw(rate))
    w = (draw(st.floats(-0.01, 0.01)), draw(st.floats(-0.01, 0.01)))
    dw = (draw(st.floats(-0.3, 0.3)), draw(st.floats(-0.3, 0.3)))
    q0 = servo_angles_from_bending_vector(np.asarray(u), RIG)
    offsets = [draw(st.floats(-0.2, 0.2)) for _ in range(4)]
    commands = []
    for _ in range(4):
        mode = draw(_MODES)
        value = draw(st.floats(-0.5, 0.5)) if mode != 'off' else 0.0
        commands.append((mode, value))
    return {
        'u': u,
        'du': du,
        'w': w,
        'dw': dw,
        'servo_angles_rad': tuple(float(q) + o for q, o in zip(q0, offsets, strict=True)),
        'commands': commands,
        'steps': draw(st.integers(1, 5)),
    }


@given(_start())
@SETTINGS
def test_single_steps_follow_the_numpy_plant(start: dict[str, object]) -> None:
    plants = _pair()
    for plant in plants:
        plant.reset(
            u=start['u'],  # type: ignore[arg-type]
            du=start['du'],  # type: ignore[arg-type]
            w=start['w'],  # type: ignore[arg-type]
            dw=start['dw'],  # type: ignore[arg-type]
            servo_angles_rad=start['servo_angles_rad'],  # type: ignore[arg-type]
        )
        for i, (mode, value) in enumerate(start['commands']):  # type: ignore[arg-type]
            plant.set_servo_command(i, mode, value)
    for _ in range(int(start['steps'])):  # type: ignore[call-overload]
        for plant in plants:
            plant.step()
        _assert_close(*plants, STEP_TOL)


def _scenario(plant: Plant) -> None:
    plant.add_slider_obstacle(
        'slider', SliderMotion((0.2, -0.2, 0.4), (0.0, 1.0, 0.0), 0.0, 0.4, speed_m_s=0.5)
    )
    plant.add_static_cylinder('post', (0.12, 0.0), 0.05)
    plant.add_static_sphere('ball', (0.15, 0.1, 0.5))
    plant.add_disturbance(SinusoidalForce(0.0, 1e9, (0.2, 0.1, 0.0), 7.0))
    plant.add_disturbance(ImpulseEvent(t_s=0.7005, impulse_n_s=(0.05, -0.02, 0.0)))
    plant.add_disturbance(ForceWindow(1.2, (0.0, 0.3, 0.0), t_end_s=1.6))
    plant.add_disturbance(PayloadStep(t_s=0.9, payload_kg=0.2))
    plant.add_disturbance(ParameterPerturbation(t_s=1.5, stiffness_scale=1.3, friction_scale=0.7))


def _command(plant: Plant, t: float) -> None:
    """100 Hz commands: position tracking of a 0.4 rad circle, then differential torques."""
    if t < 1.0:
        u = 0.4 * np.array([math.cos(2 * math.pi * 0.5 * t), math.sin(2 * math.pi * 0.5 * t)])
        q = servo_angles_from_bending_vector(u, RIG)
        for i in range(4):
            plant.set_servo_command(i, 'position', float(q[i]))
    else:
        s = 0.15 * math.sin(2 * math.pi * 2.0 * t)
        for i, sign in enumerate((1.0, 0.0, -1.0, 0.0)):
            plant.set_servo_command(i, 'torque', 0.05 + max(0.0, sign * s))


@pytest.mark.parametrize('flex_mode', [True, False])
def test_multi_second_run_with_obstacles_disturbances_and_commands(flex_mode: bool) -> None:
    """2.5 s: contacts with the post, sliders, every disturbance kind, random torque, a payload
    step and a parameter perturbation; the compiled plant advances 10 steps per call."""
    plants = _pair(seed=3, disturbance_torque_std_nm=0.02, flex_mode_enabled=flex_mode)
    for plant in plants:
        _scenario(plant)
    contacts = 0
    for k in range(250):
        t = 0.01 * k
        for plant in plants:
            _command(plant, t)
        plants[0].advance(t + 0.01)  # numpy: 10 single steps
        plants[1].advance(t + 0.01)  # compiled: one kernel call (or a few around events)
        _assert_close(*plants, RUN_TOL)
        contacts += bool(plants[1].state.contacts)
    assert plants[1].payload_kg == 0.2
    assert contacts > 0  # the run did touch the post
    for a, b in zip(
        plants[0].state.clearance_m.values(), plants[1].state.clearance_m.values(), strict=True
    ):
        assert a == pytest.approx(b, abs=RUN_TOL)


def test_shutdowns_and_reboot_match() -> None:
    """Overload (opposed servos stalled at the limit) and overheating trip the same servos at
    the same step. (Opposed, so the arm stays off its bending stop: a kink where rounding
    differences of 1e-16 may take the other branch and grow to ~1e-9 in a step.)"""
    plants = _pair()
    for plant in plants:
        plant.set_servo_command(0, 'torque', 10.0)  # beyond the limit: saturates, overloads
        plant.set_servo_command(2, 'torque', 10.0)
        plant.set_servo_temperature(1, plant.config.servo_temperature_limit_degc - 0.01)
        plant.set_servo_command(1, 'torque', 5.0)
        plant.set_servo_command(3, 'torque', 5.0)
    for _ in range(1200):
        for plant in plants:
            plant.step()
        _assert_close(*plants, RUN_TOL)
    flags = plants[1].servo_state.error_flags
    assert flags[0] and flags[1] and flags[2]
    for plant in plants:
        for i in range(4):
            plant.reboot_servo(i)
            plant.set_servo_command(i, 'position', 0.02 * i)
        plant.advance(plant.time_s + 0.3)
    _assert_close(*plants, RUN_TOL)


def test_held_bending_and_explicit_step_sizes_match() -> None:
    plants = _pair()
    for plant in plants:
        plant.reset(u=(0.2, -0.1), w=(0.004, -0.002))
        plant.hold_bending(True)
    for _ in range(200):
        for plant in plants:
            plant.step()
    _assert_close(*plants, RUN_TOL)
    assert np.array_equal(plants[1].u, [0.2, -0.1])
    for plant in plants:
        plant.hold_bending(False)
        plant.step(0.0025)  # split into 3 equal steps
        plant.step(0.0004)
    _assert_close(*plants, STEP_TOL)


def test_state_snapshots_do_not_alias_the_kernel_buffers() -> None:
    _, plant = _pair()
    plant.set_servo_command(0, 'torque', 0.3)
    plant.step()
    before = plant.state
    kept = (before.cable_tension_n.copy(), before.tip_force_n.copy(), before.u.copy())
    plant.advance(plant.time_s + 0.2)
    assert np.array_equal(before.cable_tension_n, kept[0])
    assert np.array_equal(before.tip_force_n, kept[1])
    assert np.array_equal(before.u, kept[2])
    assert not np.array_equal(plant.state.cable_tension_n, kept[0])


@settings(derandomize=True, deadline=None, max_examples=60, database=None)
@given(
    st.floats(-1.1, 1.1),  # |u| up to the rig's max bending (pi/2) on the diagonal
    st.floats(-1.1, 1.1),
    st.floats(-0.02, 0.02),
    st.floats(-0.02, 0.02),
)
def test_backbone_points_kernel_follows_the_numpy_points(
    u0: float, u1: float, w0: float, w1: float
) -> None:
    """kernels.backbone_points (paper eq. (1) per sample + the flexible mode) against the numpy
    plant's points to 1e-12 m, theta -> 0 (the series branch) and large bends included."""
    for u in ((u0, u1), (0.0, 0.0), (1e-9, -1e-9)):
        numpy_plant = Plant(PlantConfig.from_rig(RIG), seed=0, compiled=False)
        compiled = Plant(PlantConfig.from_rig(RIG), seed=0, compiled=True)
        for plant in (numpy_plant, compiled):
            plant.reset(u=u, w=(w0, w1))
        expected = numpy_plant._points(numpy_plant.u.copy())
        np.testing.assert_allclose(compiled._points(compiled.u.copy()), expected, atol=1e-12)
        np.testing.assert_allclose(
            compiled.state.backbone_points_m, numpy_plant.state.backbone_points_m, atol=1e-12
        )
