"""Plant simulation of the mock rig: flexible mode, statics, cables, servos, world, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_mock_hardware.disturbances import ImpulseEvent, ParameterPerturbation, PayloadStep
from contiro_mock_hardware.obstacles import CylinderShape, SliderMotion, SphereShape
from contiro_mock_hardware.plant import (
    HW_ERROR_OVERHEAT,
    HW_ERROR_OVERLOAD,
    GroundTruth,
    Plant,
    PlantConfig,
    flex_shape,
)
from contiro_model.cables import generalized_force_from_tensions, servo_angles_from_bending_vector
from contiro_model.dynamics import NominalDynamics
from contiro_model.kinematics import (
    backbone_point_derivatives,
    quaternion_xyzw_from_rotation,
    tip_position,
    tip_rotation,
)
from contiro_model.rig import load_rig

RIG = load_rig()
SETTINGS = settings(derandomize=True, deadline=None, max_examples=25, database=None)
DISK_R = 0.5 * RIG.disk_diameter_m
RIG_TEMP_LIMIT = PlantConfig(RIG).servo_temperature_limit_degc


def _plant(**overrides: object) -> Plant:
    return Plant(PlantConfig.from_rig(RIG, **overrides), seed=0)


def _mode_response(plant: Plant, w0: float, seconds: float) -> np.ndarray:
    plant.reset(w=(w0, 0.0))
    plant.hold_bending(True)
    out = []
    for _ in range(round(seconds / plant.config.dt_s)):
        plant.step()
        out.append(plant.w[0])
    return np.asarray(out)


def _frequency_and_damping(x: np.ndarray, dt: float) -> tuple[float, float]:
    """Mean period of upward zero crossings (interpolated) and the log decrement of peaks."""
    idx = np.nonzero((x[:-1] < 0.0) & (x[1:] >= 0.0))[0]
    crossings = (idx + x[idx] / (x[idx] - x[idx + 1])) * dt
    freq = 1.0 / float(np.mean(np.diff(crossings)))
    peaks = [x[i] for i in range(1, x.size - 1) if x[i] > x[i - 1] and x[i] >= x[i + 1]]
    decrement = math.log(peaks[0] / peaks[-1]) / (len(peaks) - 1)
    zeta = decrement / math.sqrt(4.0 * math.pi**2 + decrement**2)
    return freq, zeta


def test_free_vibration_of_the_flexible_mode_matches_configuration() -> None:
    """Mode alone (CC held): frequency and damping ratio within 5 % of rig.flex_mode_*."""
    plant = _plant()
    x = _mode_response(plant, 0.01, 3.0)
    freq, zeta = _frequency_and_damping(x, plant.config.dt_s)
    assert freq == pytest.approx(RIG.flex_mode_frequency_hz, rel=0.05)
    assert zeta == pytest.approx(RIG.flex_mode_damping_ratio, rel=0.05)
    # and the plant is sensitive to the configuration (a different mode is measured as such)
    other = _plant(flex_mode_frequency_hz=9.0, flex_mode_damping_ratio=0.08)
    freq2, zeta2 = _frequency_and_damping(_mode_response(other, 0.01, 2.0), 1e-3)
    assert freq2 == pytest.approx(9.0, rel=0.05)
    assert zeta2 == pytest.approx(0.08, rel=0.05)


def test_imu_sees_the_mode_vibration() -> None:
    """With u held the tip accelerometer reads the modal acceleration: peak ~ omega^2 w0."""
    plant = _plant()
    plant.reset(w=(0.01, 0.0))
    plant.hold_bending(True)
    peak = 0.0
    for _ in range(200):
        plant.step()
        force, rate = plant.imu_reading()
        peak = max(peak, abs(float(force[0])))
        assert np.allclose(rate, 0.0, atol=1e-12)
    omega = 2.0 * math.pi * RIG.flex_mode_frequency_hz
    assert peak == pytest.approx(omega**2 * 0.01, rel=0.05)


def test_stiffness_perturbation_doubles_the_mode_frequency() -> None:
    plant = _plant()
    plant.add_disturbance(ParameterPerturbation(t_s=0.0, stiffness_scale=4.0))
    freq, _ = _frequency_and_damping(_mode_response(plant, 0.01, 2.0), 1e-3)
    assert freq == pytest.approx(2.0 * RIG.flex_mode_frequency_hz, rel=0.02)


def test_static_sag_with_the_arm_horizontal_matches_hand_calculation() -> None:
    """Arm mounted horizontally (gravity along -x), servos off and cables slack.

    Small deflections: at u = 0 the CC Jacobian of the point at s = f L is
    ``dp/du = L f^2 C(0) [I; 0] = (L f^2 / 2) [I; 0]`` and the mode's deflection direction is the
    world x/y, so the generalized gravity forces are

        Q_u = g_x (m_d sum_j L f_j^2 / 2 + m_p L / 2),   Q_w = g_x (m_d sum_j delta_j + m_p)

    (``m_d`` per disk incl. the backbone share, ``m_p`` payload, ``delta(f) = (1 - cos pi f)/2``)
    and, stiffness being diagonal, the equilibrium is ``K u_x = Q_u``, ``k_w w_x = Q_w`` with
    ``k_w = (2 pi f_mode)^2 (m_d sum delta_j^2 + m_p)``. The tip sags by
    ``x_tip = L u_x / 2 + w_x`` (to O(theta^3)). K = 30 N m/rad and m_p = 0.5 kg keep
    theta ~ 0.05 rad, where the neglected O(theta^2) terms are < 0.1 %.
    """
    g = 9.80665
    rig = dataclasses.replace(
        RIG,
        gravity_m_s2=(-g, 0.0, 0.0),
        bending_stiffness_nm_per_rad=30.0,
        bending_damping_nms_per_rad=2.0,
        payload_kg=0.5,
    )
    cfg = PlantConfig(rig, flex_mode_damping_ratio=0.5, bending_stiffness_cubic_per_rad2=0.0)
    plant = Plant(cfg, seed=0)
    plant.reset(servo_angles_rad=(-0.5, -0.5, -0.5, -0.5))  # cables slack
    plant.advance(4.0)
    length = rig.arm_length_m
    n = rig.disk_count
    f = np.arange(1, n + 1) / n
    delta = flex_shape(f)
    m_d = rig.disk_mass_kg + rig.backbone_mass_kg / n
    m_p = rig.payload_kg
    u_hand = -g * (m_d * np.sum(length * f**2 / 2.0) + m_p * length / 2.0) / 30.0
    k_w = (2.0 * math.pi * rig.flex_mode_frequency_hz) ** 2 * (m_d * np.sum(delta**2) + m_p)
    w_hand = -g * (m_d * np.sum(delta) + m_p) / k_w
    state = plant.state
    assert all(state.cable_slack)
    assert state.u[0] == pytest.approx(u_hand, rel=5e-3)
    assert abs(state.u[1]) < 1e-9
    assert state.w[0] == pytest.approx(w_hand, rel=5e-3)
    assert state.tip_position_m[0] == pytest.approx(length * u_hand / 2.0 + w_hand, rel=5e-3)


def test_bent_equilibrium_balances_stiffness_and_gravity_moment() -> None:
    """Vertical arm held bent by a constant tip force F = (2, 0, 0) N (cables slack).

    Static equilibrium by virtual work, with the contiro_model kinematics at the simulated
    state (disk j at p_j = p_CC(u, s_j) + delta_j N_j(u) w):

        K(theta) u = J_tip^T F + sum_j m_j (J_j + delta_j dN_j/du w)^T g
        k_w w      = N_tip^T F + sum_j m_j delta_j N_j^T g

    (the tip force acts through the CC Jacobian and the mode direction at the tip).
    """
    from contiro_mock_hardware.disturbances import ForceWindow

    rig = dataclasses.replace(RIG, bending_damping_nms_per_rad=0.5)
    cfg = PlantConfig(rig, flex_mode_damping_ratio=0.5)
    plant = Plant(cfg, seed=0)
    plant.reset(servo_angles_rad=(-0.5, -0.5, -0.5, -0.5))
    force = np.array([2.0, 0.0, 0.0])
    plant.add_disturbance(ForceWindow(t_start_s=0.0, force_n=(2.0, 0.0, 0.0)))
    plant.advance(8.0)
    u, w = plant.u, plant.w
    theta = float(np.hypot(*u))
    assert 0.3 < theta < 1.2
    n = rig.disk_count
    f = np.arange(1, n + 1) / n
    delta = flex_shape(f)
    length = rig.arm_length_m
    _, jac, _ = backbone_point_derivatives(u, f, length)
    arg = u[None, :] * f[:, None]
    normals = tip_rotation(arg, length)[..., :2]
    h = 1e-6
    dn_w = np.stack(
        [
            (f[:, None, None] / (2 * h))
            * (tip_rotation(arg + e, length) - tip_rotation(arg - e, length))[..., :2]
            @ w
            for e in (np.array([h, 0.0]), np.array([0.0, h]))
        ],
        axis=-1,
    )  # (n, 3, 2): d(N_j w)/du
    masses = np.full(n, rig.disk_mass_kg + rig.backbone_mass_kg / n)
    masses[-1] += rig.payload_kg
    g = np.asarray(rig.gravity_m_s2)
    point_jac = jac + delta[:, None, None] * dn_w
    rhs_u = jac[-1].T @ force + np.einsum('m,mia,i->a', masses, point_jac, g)
    stiffness = rig.bending_stiffness_nm_per_rad * (
        1.0 + cfg.bending_stiffness_cubic_per_rad2 * theta**2
    )
    assert stiffness * u == pytest.approx(rhs_u, rel=2e-3, abs=1e-6)
    k_w = (2 * math.pi * rig.flex_mode_frequency_hz) ** 2 * (
        masses[0] * np.sum(delta**2) + rig.payload_kg
    )
    rhs_w = normals[-1].T @ force + np.einsum('m,mia,i->a', masses * delta, normals, g)
    assert k_w * w == pytest.approx(rhs_w, rel=2e-3, abs=1e-6)


def _energy(plant: Plant) -> float:
    """T + V of the plant's model: dq^T M dq / 2 (point masses at the disks, Jq = [J, delta N]),
    gravity of the deflected points, backbone (with hardening) and modal strain energy."""
    rig = plant.config.rig
    n = rig.disk_count
    f = np.arange(1, n + 1) / n
    delta = flex_shape(f)
    u, w, v = plant.u, plant.w, np.concatenate([plant.du, plant.dw])
    length = rig.arm_length_m
    points, jac, _ = backbone_point_derivatives(u, f, length)
    normals = tip_rotation(u[None, :] * f[:, None], length)[..., :2]
    points = points + delta[:, None] * (normals @ w)
    jq = np.concatenate([jac, delta[:, None, None] * normals], axis=-1)
    masses = np.full(n, rig.disk_mass_kg + rig.backbone_mass_kg / n)
    masses[-1] += rig.payload_kg
    kinetic = 0.5 * float(np.sum(masses * np.sum((jq @ v) ** 2, axis=-1)))
    gravity = -float(np.sum(masses * (points @ np.asarray(rig.gravity_m_s2))))
    th2 = float(u @ u)
    c3 = plant.config.bending_stiffness_cubic_per_rad2
    k_w = (2 * math.pi * rig.flex_mode_frequency_hz) ** 2 * (
        masses[0] * np.sum(delta**2) + rig.payload_kg
    )
    elastic = rig.bending_stiffness_nm_per_rad * (th2 / 2 + c3 * th2**2 / 4) + 0.5 * k_w * (w @ w)
    return float(kinetic + gravity + elastic)


def test_energy_is_nearly_conserved_without_damping() -> None:
    """Undamped, cables slack: T + V wanders by < 5 % of the excitation over 3 s and the error
    shrinks with dt (Lagrange's equations with the tabulated Christoffel terms conserve energy
    in continuous time; an O(1) model inconsistency would not shrink)."""
    rig = dataclasses.replace(RIG, bending_damping_nms_per_rad=0.0)
    drifts = []
    for dt in (1e-3, 2.5e-4):
        plant = Plant(PlantConfig(rig, dt_s=dt, flex_mode_damping_ratio=0.0), seed=0)
        plant.reset(servo_angles_rad=(-0.6,) * 4)
        rest = _energy(plant)
        plant.reset(u=(0.5, 0.2), w=(0.004, -0.002), servo_angles_rad=(-0.6,) * 4)
        start = _energy(plant)
        worst = 0.0
        for k in range(1, 151):
            plant.advance(0.02 * k)
            worst = max(worst, abs(_energy(plant) - start))
        drifts.append(worst / (start - rest))
    assert drifts[0] < 0.05
    assert drifts[1] < 0.6 * drifts[0]


def test_arm_settles_straight_with_slack_cables() -> None:
    plant = _plant()
    plant.reset(u=(0.3, 0.1), servo_angles_rad=(-0.5, -0.5, -0.5, -0.5))
    plant.advance(8.0)
    state = plant.state
    assert all(state.cable_slack)
    assert np.all(np.abs(state.u) < 1e-4)
    assert np.all(np.abs(state.w) < 1e-5)
    assert np.all(state.cable_tension_n == 0.0)


def test_pretension_and_contract_servo_map() -> None:
    """Servo angles from the contract map leave every cable at its pretension."""
    plant = _plant()
    u = np.array([0.2, -0.1])
    plant.reset(u=u)
    assert np.allclose(plant.state.cable_tension_n, RIG.cable_pretension_n)
    assert np.allclose(plant.servo_state.angle_rad, servo_angles_from_bending_vector(u, RIG))


@st.composite
def _commands(draw: st.DrawFn) -> list[tuple[str, float]]:
    out = []
    for _ in range(4):
        mode = draw(st.sampled_from(['off', 'torque', 'position']))
        if mode == 'torque':
            value = draw(st.floats(-8.0, 8.0, allow_nan=False))
        elif mode == 'position':
            value = draw(st.floats(-0.6, 0.6, allow_nan=False))
        else:
            value = 0.0
        out.append((mode, value))
    return out


@given(_commands(), _commands())
@SETTINGS
def test_tensions_are_never_negative(
    first: list[tuple[str, float]], second: list[tuple[str, float]]
) -> None:
    plant = _plant()
    for commands in (first, second):
        for i, (mode, value) in enumerate(commands):
            plant.set_servo_command(i, mode, value)
        for _ in range(60):
            plant.step()
            state = plant.state
            for tensions in (
                state.cable_tension_n,
                state.cable_tension_servo_n,
                state.cable_tension_tip_n,
            ):
                assert np.all(np.isfinite(tensions))
                assert np.all(tensions >= 0.0)
            assert np.all(np.isfinite(state.u)) and np.all(np.isfinite(state.w))
            assert all(abs(x) <= RIG.servo_torque_limit_nm + 1e-9 for x in state.servos.torque_nm)


def test_pulling_one_cable_bends_toward_it() -> None:
    """Torque on servo 0 (cable at beta = 0) bends the arm toward +x."""
    plant = _plant()
    plant.set_servo_command(0, 'torque', 0.3)
    plant.advance(1.0)
    assert plant.u[0] > 0.05
    assert abs(plant.u[1]) < 1e-6
    assert plant.state.tip_position_m[0] > 0.01


def test_servo_position_mode_and_quantisation() -> None:
    plant = _plant()
    for i in range(4):
        plant.set_servo_command(i, 'position', 0.0)
    plant.advance(0.2)
    target = servo_angles_from_bending_vector(np.array([0.2, 0.0]), RIG)
    for i in range(4):
        plant.set_servo_command(i, 'position', float(target[i]))
    plant.advance(5.0)  # lightly damped arm on compliant cables: ~3 s to settle
    servo = plant.servo_state
    res = RIG.servo_resolution_rad
    for i in range(4):
        assert servo.angle_measured_rad[i] / res == pytest.approx(
            round(servo.angle_measured_rad[i] / res)
        )
        assert abs(servo.angle_measured_rad[i] - servo.angle_rad[i]) <= 0.5 * res + 1e-12
        assert servo.angle_rad[i] == pytest.approx(target[i], abs=0.02)
    # Cable compliance: the arm stops short of the geometric target (k_c r^2 = 2.9 N m/rad
    # against K = 1.5 N m/rad), at the static balance K(theta) u + E(u) = r sum T_i b_i.
    u = plant.u
    assert 0.08 < u[0] < 0.2
    state = plant.state
    tau = generalized_force_from_tensions(state.cable_tension_tip_n, RIG)
    theta = float(np.hypot(*u))
    elastic = RIG.bending_stiffness_nm_per_rad * (
        1.0 + plant.config.bending_stiffness_cubic_per_rad2 * theta**2
    )
    balance = elastic * u + NominalDynamics(RIG).gravity_vector(u)
    assert tau == pytest.approx(balance, rel=0.03, abs=1e-3)


def test_speed_limit_holds_in_torque_mode() -> None:
    plant = _plant()
    plant.set_servo_command(0, 'torque', -6.0)  # pay out at full torque: free-running shaft
    peak = 0.0
    for _ in range(400):
        plant.step()
        peak = max(peak, abs(plant.servo_state.velocity_rad_s[0]))
    assert peak <= RIG.servo_max_speed_rad_s * (1.0 + 1e-6)
    assert peak > 0.8 * RIG.servo_max_speed_rad_s


def test_overload_and_overheat_shut_the_servo_down() -> None:
    plant = _plant()
    plant.set_servo_command(0, 'torque', 6.0)  # stalled against the bending stop
    plant.advance(1.5)
    state = plant.servo_state
    assert state.error_flags[0] & HW_ERROR_OVERLOAD
    assert not state.torque_enabled[0]
    plant.set_servo_command(0, 'torque', 1.0)  # ignored while in shutdown
    assert not plant.servo_state.torque_enabled[0]
    plant.reboot_servo(0)
    assert plant.servo_state.error_flags[0] == 0
    plant.set_servo_temperature(1, 79.9)
    plant.set_servo_command(1, 'torque', 5.0)  # stalled: 34 W copper loss vs 22 W cooling
    plant.advance(plant.time_s + 2.5)
    assert plant.servo_state.error_flags[1] == HW_ERROR_OVERHEAT
    assert plant.servo_state.torque_nm[1] == 0.0  # shut down, cooling again
    assert plant.servo_state.temperature_degc[1] < RIG_TEMP_LIMIT


def test_temperature_rises_with_current() -> None:
    plant = _plant()
    plant.set_servo_command(2, 'torque', 1.0)
    plant.advance(2.0)
    temps = plant.servo_state.temperature_degc
    assert temps[2] > temps[0] + 1e-3
    current = plant.servo_state.current_a[2]
    assert current == pytest.approx(1.0 / plant.config.servo_torque_constant_nm_per_a, rel=1e-3)


def test_clearance_to_placed_obstacles() -> None:
    plant = _plant()
    r = 0.5 * RIG.static_obstacle_diameter_m
    plant.add_static_sphere('s', (0.1, 0.0, 0.3))
    plant.add_static_cylinder('c', (0.0, -0.05))
    state = plant.state
    assert state.clearance_m['s'] == pytest.approx(0.1 - r - DISK_R, abs=1e-12)
    assert state.clearance_m['c'] == pytest.approx(0.05 - r - DISK_R, abs=1e-12)
    assert state.min_clearance_m == pytest.approx(0.05 - r - DISK_R, abs=1e-12)
    assert state.contacts == ()
    plant.add_static_sphere('touch', (0.03, 0.0, 0.45))
    state = plant.state
    assert state.contacts == ('touch',)
    assert state.clearance_m['touch'] == pytest.approx(0.03 - r - DISK_R, abs=1e-12)
    # bent arm: sphere 0.1 m beyond the tip along the tip axis
    plant.remove_obstacle('touch')
    u = np.array([0.6, 0.4])
    plant.reset(u=u)
    tip = tip_position(u, RIG.arm_length_m)
    axis = tip_rotation(u, RIG.arm_length_m)[:, 2]
    plant.add_static_sphere('ahead', tip + 0.1 * axis)
    assert plant.state.clearance_m['ahead'] == pytest.approx(0.1 - r - DISK_R, abs=1e-9)


def test_clearance_includes_the_flexible_deflection() -> None:
    plant = _plant()
    r = 0.5 * RIG.static_obstacle_diameter_m
    plant.add_static_sphere('s', (0.1, 0.0, RIG.arm_length_m))
    plant.reset(w=(0.02, 0.0))
    assert plant.state.clearance_m['s'] == pytest.approx(0.08 - r - DISK_R, abs=1e-9)


def test_capped_cylinder_above_the_tip() -> None:
    plant = _plant()
    plant.add_static_cylinder('post', (0.0, 0.0), diameter_m=0.02, z_min_m=0.7, z_max_m=0.9)
    assert plant.state.clearance_m['post'] == pytest.approx(0.1 - DISK_R, abs=1e-12)
    assert plant.sonar_range_m() == pytest.approx(0.1, abs=1e-12)


def test_sonar_range_on_axis_and_none() -> None:
    plant = _plant()
    assert plant.sonar_range_m() is None
    r = 0.5 * RIG.static_obstacle_diameter_m
    plant.add_static_sphere('far', (0.0, 0.0, 1.6))
    assert plant.sonar_range_m() == pytest.approx(1.0 - r, abs=1e-12)
    plant.add_static_sphere('near', (0.0, 0.0, 1.0))
    assert plant.state.sonar_range_m == pytest.approx(0.4 - r, abs=1e-12)
    plant.remove_obstacle('near')
    plant.remove_obstacle('far')
    # off the beam: 30 deg off the axis at 0.5 m (beam half angle 7.5 deg) -> nothing
    off = 0.5 * np.array([math.sin(math.radians(30.0)), 0.0, math.cos(math.radians(30.0))])
    plant.add_static_sphere('side', np.array([0.0, 0.0, RIG.arm_length_m]) + off)
    assert plant.sonar_range_m() is None
    # beyond the maximum range -> None
    plant.add_static_sphere('beyond', (0.0, 0.0, RIG.arm_length_m + RIG.sonar_max_range_m + 0.5))
    assert plant.sonar_range_m() is None


def test_sonar_sees_inside_the_cone_and_along_a_bent_tip() -> None:
    plant = _plant()
    r = 0.5 * RIG.static_obstacle_diameter_m
    half = 0.5 * RIG.sonar_field_of_view_rad
    ang = 0.8 * half
    centre = np.array([0.0, 0.0, RIG.arm_length_m]) + 0.5 * np.array(
        [math.sin(ang), 0.0, math.cos(ang)]
    )
    plant.add_static_sphere('edge', centre)
    assert plant.sonar_range_m() == pytest.approx(0.5 - r, abs=1e-12)
    plant.remove_obstacle('edge')
    # arm bent 90 deg toward +x: the sensor looks along +x at a vertical post
    u = np.array([math.pi / 2, 0.0])
    plant.reset(u=u)
    tip = tip_position(u, RIG.arm_length_m)
    plant.add_static_cylinder('post', (1.0, tip[1]), z_min_m=0.0, z_max_m=0.6)
    assert plant.sonar_range_m() == pytest.approx(1.0 - r - tip[0], abs=1e-9)


@pytest.mark.parametrize('profile', ['constant', 'back_and_forth', 'stop_and_go'])
def test_slider_profiles_respect_speed_and_limits(profile: str) -> None:
    motion = SliderMotion(
        origin_m=(0.15, -0.2, 0.4),
        axis=(0.0, 1.0, 0.0),
        s_min_m=0.0,
        s_max_m=0.4,
        speed_m_s=RIG.slider_max_speed_m_s,
        profile=profile,  # type: ignore[arg-type]
        s0_m=0.1,
        go_s=0.3,
        stop_s=0.2,
    )
    dt = 1e-3
    times = np.arange(0.0, 4.0, dt)
    s = np.array([motion.position_along(t)[0] for t in times])
    rates = np.array([motion.position_along(t)[1] for t in times])
    assert np.all(s >= 0.0) and np.all(s <= 0.4)
    assert np.max(np.abs(np.diff(s))) / dt <= RIG.slider_max_speed_m_s * (1.0 + 1e-9)
    assert np.max(np.abs(rates)) <= RIG.slider_max_speed_m_s
    if profile == 'constant':
        assert s[-1] == pytest.approx(0.4)
    else:
        assert s.min() == pytest.approx(0.0, abs=1e-3) and s.max() == pytest.approx(0.4, abs=1e-3)
    if profile == 'stop_and_go':
        assert np.count_nonzero(rates == 0.0) > 0.3 * times.size
    # the plant reports the carriage position and velocity
    plant = _plant()
    plant.add_slider_obstacle('dyn', motion)
    plant.advance(0.9)
    (snap,) = plant.state.obstacles
    pos, vel = motion.position(plant.time_s)
    assert (
        snap.dynamic and np.allclose(snap.position_m, pos) and np.allclose(snap.velocity_m_s, vel)
    )


def test_slider_faster_than_the_rig_is_rejected() -> None:
    plant = _plant()
    motion = SliderMotion((0.0, 0.0, 0.3), (1.0, 0.0, 0.0), -0.2, 0.2, speed_m_s=0.8)
    with pytest.raises(ValueError, match='slider'):
        plant.add_slider_obstacle('fast', motion)


def test_payload_step_and_impulse() -> None:
    plant = _plant()
    plant.add_disturbance(PayloadStep(t_s=0.05, payload_kg=1.0))
    plant.add_disturbance(ImpulseEvent(t_s=0.1, impulse_n_s=(0.05, 0.0, 0.0)))
    plant.advance(0.04)
    assert plant.payload_kg == pytest.approx(RIG.payload_kg)
    plant.advance(0.06)
    assert plant.payload_kg == 1.0
    assert np.allclose(plant.u, 0.0, atol=1e-12)
    plant.advance(0.2)
    assert plant.u[0] > 1e-3  # pushed toward +x
    assert abs(plant.u[1]) < 1e-9


def test_deterministic_for_a_seed() -> None:
    def run(seed: int) -> np.ndarray:
        plant = Plant(PlantConfig.from_rig(RIG, disturbance_torque_std_nm=0.05), seed=seed)
        plant.set_servo_command(0, 'torque', 0.2)
        plant.set_servo_command(1, 'position', 0.01)
        plant.advance(0.5)
        s = plant.state
        return np.concatenate([s.u, s.du, s.w, s.dw, s.servos.angle_rad, s.cable_tension_n])

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_outputs_at_rest() -> None:
    plant = _plant()
    state = plant.state
    assert np.allclose(state.imu_specific_force_m_s2, (0.0, 0.0, 9.80665), atol=1e-9)
    assert np.allclose(state.tip_quaternion_xyzw, (0.0, 0.0, 0.0, 1.0))
    assert state.backbone_points_m.shape == (plant.config.clearance_sample_count, 3)
    assert state.tip_position_m == pytest.approx((0.0, 0.0, RIG.arm_length_m))
    rot = tip_rotation(np.array([0.4, -0.3]), 0.6)
    q = quaternion_xyzw_from_rotation(rot)
    x, y, z, w = q
    back = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    assert np.allclose(back, rot)


def test_imu_rate_matches_tip_frame_motion() -> None:
    """The gyro rate integrates the tip rotation: R(t+dt) ~ R(t) exp(omega dt)."""
    plant = _plant()
    plant.reset(u=(0.4, 0.1), du=(0.5, -1.0), servo_angles_rad=(-0.5, -0.5, -0.5, -0.5))
    _, rate = plant.imu_reading()
    r0 = tip_rotation(plant.u, 0.6)
    du = plant.du
    h = 1e-6
    r1 = tip_rotation(plant.u + h * du, 0.6)
    omega_hat = r0.T @ (r1 - r0) / h
    assert rate == pytest.approx([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]], abs=1e-4)


def test_table_matches_direct_kinematics() -> None:
    """The tabulated mass matrix equals sum m J^T J from contiro_model (rel. 1e-3)."""
    plant = _plant()
    n = RIG.disk_count
    f = np.arange(1, n + 1) / n
    m = np.full(n, RIG.disk_mass_kg + RIG.backbone_mass_kg / n)
    m[-1] += RIG.payload_kg
    rng = np.random.default_rng(3)
    for _ in range(20):
        u = rng.uniform(-1.1, 1.1, 2)
        _, jac, _ = backbone_point_derivatives(u, f, RIG.arm_length_m)
        rot = tip_rotation(u[None, :] * f[:, None], RIG.arm_length_m)
        jq = np.concatenate([jac, flex_shape(f)[:, None, None] * rot[..., :2]], axis=-1)
        direct = np.einsum('m,mai,mak->ik', m, jq, jq)
        row = plant._lookup(float(u[0]), float(u[1]))
        table = (m[0] * row[:16] + RIG.payload_kg * row[104:120]).reshape(4, 4)
        assert np.allclose(table, direct, rtol=1e-3, atol=1e-3 * np.max(np.abs(direct)))


def test_bad_input_raises() -> None:
    plant = _plant()
    with pytest.raises(ValueError, match='mode'):
        plant.set_servo_command(0, 'velocity', 1.0)
    with pytest.raises(ValueError, match='index'):
        plant.set_servo_command(4, 'off')
    with pytest.raises(ValueError, match='finite'):
        plant.set_servo_command(0, 'torque', math.nan)
    with pytest.raises(ValueError, match='bending'):
        plant.reset(u=(2.0, 0.0))
    with pytest.raises(ValueError, match='dt_s'):
        PlantConfig.from_rig(RIG, dt_s=0.5)
    with pytest.raises(ValueError, match='unknown'):
        PlantConfig.from_rig(RIG, no_such_field=1.0)
    with pytest.raises(ValueError, match='already'):
        plant.add_static_sphere('a', (0.1, 0.1, 0.1))
        plant.add_static_sphere('a', (0.1, 0.1, 0.1))
    with pytest.raises(ValueError):
        CylinderShape(0.01, 0.5, 0.2)
    with pytest.raises(ValueError):
        SphereShape(-1.0)


def test_sphere_cone_range_matches_dense_ray_casting() -> None:
    """Closed-form sphere-in-cone range vs the minimum over a dense fan of rays in the cone."""
    from contiro_mock_hardware.obstacles import Obstacle, ObstacleField

    rng = np.random.default_rng(11)
    half = 0.5 * RIG.sonar_field_of_view_rad
    axis = np.array([0.0, 0.0, 1.0])
    # dense rays: 60 rings x 120 azimuths uniformly in angle inside the cone
    ang = np.linspace(0.0, half, 60)[:, None]
    phi = np.linspace(0.0, 2 * math.pi, 120, endpoint=False)[None, :]
    rays = np.stack(
        [np.sin(ang) * np.cos(phi), np.sin(ang) * np.sin(phi), np.cos(ang) * np.ones_like(phi)],
        axis=-1,
    ).reshape(-1, 3)
    hits = 0
    for _ in range(40):
        radius = rng.uniform(0.01, 0.08)
        dist = rng.uniform(0.2, 1.5)
        gamma = rng.uniform(0.0, 2.0 * half)
        azim = rng.uniform(0.0, 2 * math.pi)
        centre = dist * np.array(
            [math.sin(gamma) * math.cos(azim), math.sin(gamma) * math.sin(azim), math.cos(gamma)]
        )
        field = ObstacleField()
        field.add(Obstacle('s', SphereShape(radius), (centre[0], centre[1], centre[2])))
        exact = field.cone_range(np.zeros(3), axis, RIG.sonar_field_of_view_rad, 0.0)
        b = rays @ centre
        disc = b * b - (centre @ centre - radius * radius)
        t = b - np.sqrt(np.where(disc >= 0.0, disc, 0.0))
        valid = (disc >= 0.0) & (t > 0.0)
        brute = float(np.min(t[valid])) if np.any(valid) else math.inf
        if exact is None:
            assert brute == math.inf
            continue
        hits += 1
        assert exact <= brute + 1e-9
        assert brute - exact < 2e-3
    assert hits >= 10


def test_flex_mode_can_be_disabled() -> None:
    """flex_mode_enabled=False: a CC-only arm (w stays 0), no extra internal steps."""
    plant = _plant(flex_mode_enabled=False)
    assert plant.highest_frequency_hz() < 10.0
    plant.set_servo_command(0, 'torque', 0.5)
    plant.advance(0.5)
    assert plant.u[0] > 0.05
    assert np.all(plant.w == 0.0) and np.all(plant.dw == 0.0)
    with pytest.raises(ValueError, match='flex_mode_enabled'):
        plant.reset(w=(0.01, 0.0))
    flexible = _plant()
    flexible.set_servo_command(0, 'torque', 0.5)
    flexible.advance(0.5)
    assert abs(flexible.w[0]) > 1e-4


@SETTINGS
@given(
    st.floats(-0.8, 0.8),
    st.floats(-0.8, 0.8),
    st.floats(-1.0, 1.0),
    st.floats(-0.5, 0.5),
    st.booleans(),
    st.integers(0, 40),
)
def test_ground_truth_into_matches_the_full_state(
    u0: float, u1: float, du0: float, torque_nm: float, compiled: bool, steps: int
) -> None:
    """The /mock/* ground truth filled in place equals the full snapshot's fields (the oracle)
    to 1e-12, numpy and compiled plant, with and without obstacles, a contact included, and a
    reused ``GroundTruth`` (its arrays filled, not replaced); u = 0 (straight arm) included."""
    plant = Plant(PlantConfig.from_rig(RIG), seed=0, compiled=compiled)
    plant.reset(u=(u0, u1), du=(du0, 0.0))
    plant.set_servo_command(0, 'torque', torque_nm)
    truth = GroundTruth()
    arrays = (truth.u, truth.tip_position_m, truth.cable_tension_n)
    for obstacles in range(3):
        if obstacles == 1:
            plant.add_static_sphere('touch', (0.0, 0.0, 0.45))  # on the straight arm's axis
        elif obstacles == 2:
            plant.add_slider_obstacle(
                'slider', SliderMotion((0.1, 0.0, 0.55), (0.0, 1.0, 0.0), -0.2, 0.2, 0.1)
            )
        plant.steps(steps)
        state = plant.state
        assert plant.ground_truth_into(truth) is truth
        assert truth.time_s == state.time_s
        for name in (
            'u',
            'du',
            'tip_position_m',
            'tip_quaternion_xyzw',
            'imu_specific_force_m_s2',
            'cable_tension_n',
        ):
            np.testing.assert_allclose(getattr(truth, name), getattr(state, name), atol=1e-12)
        assert truth.min_clearance_m == pytest.approx(state.min_clearance_m, abs=1e-12)
        assert truth.contact == bool(state.contacts)
        assert [o.obstacle_id for o in truth.obstacles] == [o.obstacle_id for o in state.obstacles]
        for mine, theirs in zip(truth.obstacles, state.obstacles, strict=True):
            np.testing.assert_allclose(mine.position_m, theirs.position_m, atol=1e-12)
            np.testing.assert_allclose(mine.velocity_m_s, theirs.velocity_m_s, atol=1e-12)
    assert all(
        a is b
        for a, b in zip(arrays, (truth.u, truth.tip_position_m, truth.cable_tension_n), strict=True)
    )
