"""The MuJoCo plant (mujoco_model.py, mujoco_plant.py): the chain against the CC model and
against physics, each check printing the figure docs/mock_hardware.md quotes.

- the tendon lengths of the evenly bent chain against the cable map ``dl = A u`` (paper
  eq. (2)-(3)) over the workspace: where the two differ is model mismatch the controller sees;
- static bending under cable tension against the CC plant, over directions and tensions;
- the first bending mode with the cables held: its frequency against the linearised chain
  (:func:`linear_modes`) and against the CC plant's assumed 6.0 Hz, its damping ratio against
  the configured one, and what the IMU sees of it;
- energy with every damping off (the integrator's drift);
- contacts: the chain stops at an obstacle the CC plant passes through;
- ``kernels.chain_forces`` against a numpy reference, and the CC bending vector read off the
  tip tangent.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_mock_hardware import kernels
from contiro_mock_hardware.disturbances import ImpulseEvent, PayloadStep
from contiro_mock_hardware.mock_rig import MockRig, Scenario
from contiro_mock_hardware.mujoco_model import (
    ChainModel,
    build_chain_model,
    even_bend_quaternion,
    linear_modes,
)
from contiro_mock_hardware.mujoco_plant import MujocoPlant, _bending_rate, bending_from_tangent
from contiro_mock_hardware.plant import Plant, PlantConfig, servo_constants
from contiro_model.cables import cable_matrix, servo_angles_from_bending_vector
from contiro_model.kinematics import tip_position, tip_rotation
from contiro_model.rig import load_rig

RIG = load_rig()
CONFIG = PlantConfig.from_rig(RIG)
N = RIG.disk_count


@pytest.fixture(scope='module')
def chain_plant() -> MujocoPlant:
    return MujocoPlant(CONFIG)


def _bend_evenly(chain: ChainModel, u: np.ndarray, qpos: np.ndarray) -> None:
    quaternion = even_bend_quaternion(u, N)
    for address in chain.joint_qpos:
        qpos[address : address + 4] = quaternion


def _hold(plant: Plant | MujocoPlant, u: np.ndarray) -> None:
    angles = servo_angles_from_bending_vector(u, RIG)
    for i in range(4):
        plant.set_servo_command(i, 'position', float(angles[i]))


# ---------------------------------------------------------------------------- geometry
def test_tendon_lengths_follow_the_cable_map_to_first_order() -> None:
    """``dl = A u`` (eq. (3)) is the first-order term of the chain's tendon lengths; the
    second-order term (inner cables shorten less than outer ones lengthen) is the mismatch."""
    chain = build_chain_model(CONFIG)
    model, data = chain.model, mujoco.MjData(chain.model)
    a = cable_matrix(RIG)
    worst_abs = 0.0
    worst_small = 0.0
    for theta in np.linspace(0.05, RIG.max_bending_rad, 10):
        for phi in np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False):
            u = theta * np.array([math.cos(phi), math.sin(phi)])
            _bend_evenly(chain, u, data.qpos)
            mujoco.mj_kinematics(model, data)
            mujoco.mj_tendon(model, data)
            error = float(np.max(np.abs(data.ten_length - chain.tendon_length0_m - a @ u)))
            worst_abs = max(worst_abs, error)
            if theta <= 0.3:
                worst_small = max(worst_small, error / float(np.max(np.abs(a @ u))))
    print(
        f'\n[mujoco cable map] max |dl - A u| {worst_abs * 1e3:.3f} mm over |u| <= 90 deg '
        f'(A u up to {RIG.cable_hole_radius_m * RIG.max_bending_rad * 1e3:.1f} mm); '
        f'relative at |u| <= 0.3 rad {worst_small:.4f}'
    )
    assert worst_small < 0.03  # first order: the map holds for small bending
    # second order: bounded by the segment geometry (r theta^2 / (2 n) x a few)
    assert worst_abs < 2.0e-3


def test_the_evenly_bent_chain_is_the_cc_arc(chain_plant: MujocoPlant) -> None:
    """Disk orientations are exact; positions are the tangent polygon of the arc."""
    chain = chain_plant.chain
    model, data = chain.model, mujoco.MjData(chain.model)
    worst = 0.0
    for u in ([0.3, 0.1], [1.0, -0.8], [0.0, 1.5]):
        vec = np.array(u)
        _bend_evenly(chain, vec, data.qpos)
        mujoco.mj_kinematics(model, data)
        tip = data.xpos[chain.tip_body]
        worst = max(worst, float(np.linalg.norm(tip - tip_position(vec, RIG.arm_length_m))))
        rot = data.xmat[chain.tip_body].reshape(3, 3)
        np.testing.assert_allclose(rot[:, 2], tip_rotation(vec, RIG.arm_length_m)[:, 2], atol=1e-9)
        np.testing.assert_allclose(bending_from_tangent(rot[:, 2]), vec, atol=1e-9)
    print(f'\n[mujoco chain vs CC arc] tip position differs by at most {worst * 1e3:.3f} mm')
    assert worst < 2e-3


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.0, 1.55),
    st.floats(0.0, 2.0 * math.pi),
    st.floats(-2.0, 2.0),
    st.floats(-2.0, 2.0),
)
def test_bending_read_off_the_tangent_inverts_the_cc_map(
    theta: float, phi: float, rate0: float, rate1: float
) -> None:
    u = theta * np.array([math.cos(phi), math.sin(phi)])
    du = np.array([rate0, rate1])
    length = RIG.arm_length_m
    tangent = tip_rotation(u, length)[:, 2]
    np.testing.assert_allclose(bending_from_tangent(tangent), u, atol=1e-9)
    h = 1e-6
    tangent_rate = (
        tip_rotation(u + h * du, length)[:, 2] - tip_rotation(u - h * du, length)[:, 2]
    ) / (2.0 * h)
    np.testing.assert_allclose(_bending_rate(tangent, tangent_rate), du, atol=1e-5)


# ---------------------------------------------------------------------------- statics
@pytest.mark.parametrize('tension_n', [20.0, 60.0, 120.0])
def test_static_bending_under_tension_matches_the_cc_plant(tension_n: float) -> None:
    """Servos in torque mode: the bending each plant settles at under the same cable pulls
    (pretension on all, ``tension_n`` more on one or two), after 5 s. Gear and capstan
    friction off: with them each plant stops somewhere in a stiction band of ~+-8 N of
    tension, which would measure the friction, not the elastic model."""
    rig = dataclasses.replace(RIG, cable_friction_coefficient=0.0)
    config = PlantConfig.from_rig(rig, servo_coulomb_friction_nm=0.0)
    worst_rel = 0.0
    for pulled in ((0,), (1,), (0, 1)):
        settled = []
        for plant in (Plant(config), MujocoPlant(config)):
            for i in range(4):
                extra = tension_n if i in pulled else 0.0
                plant.set_servo_command(i, 'torque', rig.pulley_radius_m * (2.0 + extra))
            plant.steps(5000)
            settled.append(plant.u)
        cc, chain = settled
        rel = float(np.linalg.norm(chain - cc) / np.linalg.norm(cc))
        worst_rel = max(worst_rel, rel)
        print(
            f'\n[mujoco statics] pull {tension_n:.0f} N on cables {pulled}: CC u = {cc.round(4)}, '
            f'chain u = {chain.round(4)} rad, difference {100 * rel:.1f} %'
        )
    # the chain bends more, the more it is bent: between disks a cable runs on a chord, whose
    # lever arm about the joint grows with the joint's angle (the second-order term of the
    # cable map test): measured 2.7 % at |u| = 0.18 rad, 5.5 % at 0.53, 8.0 % at 0.98 and
    # 13.0 % at 1.28 rad (the diagonal pull of 120 N)
    assert worst_rel < 0.15


# ---------------------------------------------------------------------------- dynamics
def _ring_down(plant: Plant | MujocoPlant) -> tuple[np.ndarray, np.ndarray]:
    """Servos holding the straight arm, a 10 mN s lateral tip impulse; the IMU's lateral
    specific force over 4 s at 1 kHz."""
    _hold(plant, np.zeros(2))
    plant.steps(500)
    plant.add_disturbance(
        ImpulseEvent(t_s=plant.time_s + 0.01, impulse_n_s=(0.01, 0.0, 0.0), duration_s=0.005)
    )
    plant.steps(10)
    out = []
    for _ in range(4000):
        plant.steps(1)
        out.append(plant.imu_reading()[0][0])
    signal = np.array(out)
    return signal - signal.mean(), np.fft.rfftfreq(signal.size, CONFIG.dt_s)


def _first_mode(signal: np.ndarray, freqs: np.ndarray) -> tuple[float, float]:
    """Frequency [Hz] of the largest spectral peak below 10 Hz, and its damping ratio from the
    decay of the signal band-passed around it (log decrement of successive peaks)."""
    spectrum = np.abs(np.fft.rfft(signal))
    band = (freqs > 0.5) & (freqs < 10.0)
    peak = float(freqs[band][np.argmax(spectrum[band])])
    keep = (freqs > 0.5 * peak) & (freqs < 1.5 * peak)
    filtered = np.fft.irfft(np.where(keep, np.fft.rfft(signal), 0.0), n=signal.size)
    inner = filtered[200:-200]  # the band-pass rings at both ends
    tops = [
        inner[i]
        for i in range(1, inner.size - 1)
        if inner[i] > inner[i - 1] and inner[i] >= inner[i + 1] and inner[i] > 0.0
    ]
    decrement = math.log(tops[0] / tops[-1]) / (len(tops) - 1)
    return peak, decrement / math.sqrt(4.0 * math.pi**2 + decrement**2)


def test_first_bending_mode_frequency_and_damping() -> None:
    chain = build_chain_model(CONFIG)
    predicted = float(linear_modes(chain, CONFIG)[0])
    free = float(linear_modes(chain, CONFIG, cables_held=False)[0])
    f_chain, zeta_chain = _first_mode(*_ring_down(MujocoPlant(CONFIG)))
    f_cc, zeta_cc = _first_mode(*_ring_down(Plant(CONFIG)))
    print(
        f'\n[mujoco first mode] chain: {f_chain:.2f} Hz, damping ratio {zeta_chain:.3f} '
        f'(linearised, cables held {predicted:.2f} Hz, cables free {free:.2f} Hz; configured '
        f'damping {CONFIG.chain_damping_ratio}); CC plant, same test: {f_cc:.2f} Hz, '
        f'{zeta_cc:.3f} (its mode: {CONFIG.mode_frequency_hz} Hz / {CONFIG.mode_damping_ratio} '
        'with u held)'
    )
    assert f_chain == pytest.approx(predicted, rel=0.1)
    # the joints give the configured ratio; the servos and cables add a little
    assert CONFIG.chain_damping_ratio * 0.7 <= zeta_chain <= CONFIG.chain_damping_ratio * 2.5


def test_the_chain_is_stable_at_one_millisecond() -> None:
    """The highest bending mode with the cables held, times the step, stays well inside
    the explicit stepping limit (omega dt < 2); the armature is what keeps it there."""
    chain = build_chain_model(CONFIG)
    highest = float(linear_modes(chain, CONFIG)[-1])
    omega_dt = 2.0 * math.pi * highest * CONFIG.dt_s
    bare = PlantConfig.from_rig(RIG, chain_joint_armature_kg_m2=0.0)
    bare_highest = float(linear_modes(build_chain_model(bare), bare)[-1])
    print(
        f'\n[mujoco stability] highest bending mode {highest:.1f} Hz (omega dt {omega_dt:.2f}); '
        f'without the armature {bare_highest:.1f} Hz '
        f'(omega dt {2.0 * math.pi * bare_highest * CONFIG.dt_s:.2f})'
    )
    assert omega_dt < 1.0


def test_energy_is_kept_with_every_damping_off() -> None:
    """No damping, no cables (tendon motors idle), gravity on: the chain bent evenly to 0.3 rad
    and let go swings for 5 s, inside its stops. MuJoCo's step is then semi-implicit Euler:
    the total energy oscillates within a band and does not drift."""
    config = PlantConfig.from_rig(RIG, chain_damping_ratio_value=0.0)
    chain = build_chain_model(config)
    model = chain.model
    model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    data = mujoco.MjData(model)
    _bend_evenly(chain, np.array([0.3, 0.1]), data.qpos)
    mujoco.mj_forward(model, data)
    energies = []
    constraints = 0
    for _ in range(5000):
        mujoco.mj_step(model, data)
        energies.append(float(data.energy[0] + data.energy[1]))
        constraints = max(constraints, int(data.nefc))
    energy = np.array(energies)
    scale = float(np.mean(energy[:1000]))
    band = float(energy.max() - energy.min()) / scale
    drift = float(np.mean(energy[-1000:]) - scale) / scale
    print(
        f'\n[mujoco energy] 5 s undamped from 0.3 rad: energy {scale * 1e3:.2f} mJ, band '
        f'{100 * band:.2f} %, drift (last s vs first s) {100 * drift:+.3f} %'
    )
    assert constraints == 0, 'the swing must stay inside the stops (they dissipate)'
    assert abs(drift) < 0.01
    assert band < 0.10


# ---------------------------------------------------------------------------- contacts
def test_the_chain_stops_at_an_obstacle_the_cc_plant_passes_through() -> None:
    """A 50 mm post beside the arm, the servos commanded to bend into it."""
    clearances = []
    for plant in (Plant(CONFIG), MujocoPlant(CONFIG)):
        plant.add_static_cylinder('post', (0.18, 0.0), 0.05)
        _hold(plant, np.array([0.9, 0.0]))
        plant.steps(3000)
        clearances.append(plant.state.min_clearance_m)
    cc, chain = clearances
    print(
        f'\n[mujoco contact] bent into a post: CC plant clearance {cc * 1e3:.1f} mm (passes '
        f'through), chain {chain * 1e3:.1f} mm (held by the contact)'
    )
    assert cc < -0.02
    assert chain > -0.005


# ---------------------------------------------------------------------------- the kernel
def test_chain_forces_matches_a_numpy_reference() -> None:
    rng = np.random.default_rng(3)
    config = PlantConfig.from_rig(RIG, disturbance_torque_std_nm=0.05)
    consts = servo_constants(config)
    chain = build_chain_model(config)
    n = chain.joint_qpos.shape[0]
    qpos = np.zeros(chain.model.nq)
    rotation_vectors = rng.normal(0.0, 0.05, (n, 3))
    for j, address in enumerate(chain.joint_qpos):
        angle = float(np.linalg.norm(rotation_vectors[j]))
        axis = rotation_vectors[j] / angle
        qpos[address : address + 4] = [math.cos(angle / 2), *(math.sin(angle / 2) * axis)]
    ten_length = chain.tendon_length0_m + rng.normal(0.0, 1e-3, 4)
    ten_velocity = rng.normal(0.0, 0.01, 4)
    tip_xmat = tip_rotation(np.array([0.4, -0.3]), RIG.arm_length_m).ravel()
    servos = np.zeros((4, kernels.SERVO_FIELDS))
    servos[:, kernels.S_MODE] = kernels.MODE_POSITION
    servos[:, kernels.S_Q] = rng.normal(0.0, 0.1, 4)
    servos[:, kernels.S_GOAL] = servos[:, kernels.S_Q] + 0.01
    servos[:, kernels.S_TEMP] = 25.0
    params = np.array([0.05, 1.2, 1.0, 1.0, 1.0])
    windows = np.array([[0.0, 1.0, 0.1, -0.2, 0.3]])
    random_torque = np.array([0.01, -0.02])
    stiffness, torsion = 18.0, 18.0 / 1.3
    hardening = N * N * config.bending_stiffness_cubic_per_rad2
    # the reference: the same servo step on copies, then the forces written out in numpy
    ref_servos = servos.copy()
    ref_out = np.zeros(kernels.OUT_SIZE)
    mean_tip = np.zeros(4)
    theta = math.atan2(math.hypot(tip_xmat[2], tip_xmat[5]), tip_xmat[8])
    kernels.servo_substeps(
        1e-3,
        ten_length - chain.tendon_length0_m,
        ten_velocity.copy(),
        theta,
        ref_servos,
        consts,
        params,
        ref_out,
        mean_tip,
    )
    decay = math.exp(-2.0 * math.pi * config.disturbance_torque_bandwidth_hz * 1e-3)
    scale = config.disturbance_torque_std_nm * math.sqrt(1.0 - decay * decay)
    ref_random = decay * random_torque + scale * np.array([0.5, -1.5])
    rx, ry, rz = rotation_vectors.T
    tau = -stiffness * 1.2 * hardening * (rx * rx + ry * ry)
    ref_qfrc = np.zeros(chain.model.nv)
    ref_qfrc[chain.bend_dof[:, 0]] = tau * rx - ref_random[1]
    ref_qfrc[chain.bend_dof[:, 1]] = tau * ry + ref_random[0]
    ref_qfrc[chain.torsion_dof] = -(torsion - stiffness) * 1.2 * rz

    out = np.zeros(kernels.OUT_SIZE)
    work = np.zeros(kernels.CHAIN_WORK_SIZE)
    ctrl = np.zeros(4)
    qfrc = np.zeros(chain.model.nv)
    xfrc = np.zeros(6)
    kernels.chain_forces(
        0.5,
        1e-3,
        ten_length,
        chain.tendon_length0_m,
        ten_velocity,
        tip_xmat,
        qpos,
        chain.joint_qpos,
        chain.bend_dof,
        chain.torsion_dof,
        stiffness,
        torsion,
        hardening,
        servos,
        consts,
        params,
        random_torque,
        0.5,
        -1.5,
        np.zeros((0, 5)),
        windows,
        np.zeros((0, 7)),
        out,
        work,
        ctrl,
        qfrc,
        xfrc,
    )
    np.testing.assert_allclose(ctrl, -mean_tip, rtol=1e-12)
    np.testing.assert_allclose(servos, ref_servos, rtol=1e-12)
    np.testing.assert_allclose(random_torque, ref_random, rtol=1e-12)
    np.testing.assert_allclose(qfrc, ref_qfrc, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(xfrc[:3], [0.1, -0.2, 0.3])
    assert n == N


# ---------------------------------------------------------------------------- interface
def test_payload_step_changes_the_tip_mass(chain_plant: MujocoPlant) -> None:
    plant = MujocoPlant(CONFIG)
    plant.add_disturbance(PayloadStep(t_s=0.1, payload_kg=0.5))
    plant.steps(200)
    assert plant.payload_kg == 0.5
    assert plant.model.body_mass[plant.chain.payload_body] == pytest.approx(0.5)


def test_reset_rejects_a_flexible_offset_and_cc_only_options() -> None:
    plant = MujocoPlant(CONFIG)
    with pytest.raises(ValueError, match='w = dw = 0'):
        plant.reset(w=(0.01, 0.0))
    with pytest.raises(ValueError, match='physics: cc'):
        MujocoPlant(PlantConfig.from_rig(RIG, flex_mode_enabled=False))


def test_mock_rig_selects_the_plant() -> None:
    scenario = Scenario()
    assert isinstance(MockRig(RIG, scenario, serial=False, physics='mujoco').plant, MujocoPlant)
    assert isinstance(MockRig(RIG, scenario, serial=False).plant, Plant)
    assert isinstance(MockRig(RIG, scenario, serial=False, physics='cc').plant, Plant)
    with pytest.raises(ValueError, match="'mujoco' or 'cc'"):
        MockRig(RIG, scenario, serial=False, physics='bullet')


def test_reset_bends_the_chain_evenly_with_pretension() -> None:
    plant = MujocoPlant(CONFIG)
    plant.reset(u=(0.4, -0.2))
    np.testing.assert_allclose(plant.u, [0.4, -0.2], atol=1e-9)
    # servo angles from the chain's own tendon lengths: every cable at its pretension (the CC
    # map's angles would leave all four slack here, the chords being ~0.1 mm shorter)
    np.testing.assert_allclose(plant.state.cable_tension_n, RIG.cable_pretension_n, rtol=1e-9)
