"""The compiled control kernels against the readable numpy code (the oracle).

Tolerances: single evaluations (kinematics, Coriolis matrix, allocation, servo angles) to
``1e-12`` relative (plus an absolute floor scaled to the values); the stateful controllers over
multi-step input sequences (observer, integral, adaptive gain, vibration filter all carried) to
``1e-9`` relative / ``1e-9`` absolute on every output and debug value. Only the order of floating
point operations differs (Sherman-Morrison instead of ``np.linalg.solve``, scalar sums instead of
``einsum``), so the two paths agree to rounding; ``1e-9`` leaves room for its growth over the
sequences. theta -> 0 (u = 0 exactly, and 1e-9 rad) and the closed-form branch of the shape
functions (large ``|u|``) are included.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_control import kernels
from contiro_control.allocation import TensionAllocator, servo_commands
from contiro_control.controller import (
    Biquad,
    ControlOutput,
    SampledReference,
    StateAgePolicy,
    StateFilter,
    allocation_array,
)
from contiro_control.fntsmc import FntsmcController, FntsmcGains
from contiro_control.ritsmc import AdoRitsmcController, RitsmcGains
from contiro_model import kinematics
from contiro_model.dynamics import NominalDynamics
from contiro_model.rig import load_rig

RIG = load_rig()
MODEL = NominalDynamics(RIG)
FRACTIONS, MASSES, PARAMS = MODEL.kernel_model()
ALLOC = allocation_array(RIG)
SETTINGS = settings(max_examples=60, deadline=None)
SEQ_SETTINGS = settings(max_examples=25, deadline=None)
RTOL = 1e-12
SEQ_RTOL = 1e-9
SEQ_ATOL = 1e-9

component = st.floats(-3.0, 3.0, allow_nan=False)
small = st.sampled_from([0.0, 1e-12, 1e-9, -1e-6, 1e-3])


@st.composite
def bending(draw: Any) -> np.ndarray:
    """Bending vectors: general, near zero (theta -> 0) and exactly zero."""
    kind = draw(st.sampled_from(['general', 'tiny', 'zero']))
    if kind == 'zero':
        return np.zeros(2)
    if kind == 'tiny':
        return np.array([draw(small), draw(small)])
    return np.array([draw(component), draw(component)])


@SETTINGS
@given(bending())
def test_tip_rotation_and_jacobian_match_kinematics(u: np.ndarray) -> None:
    rot = np.array(kernels.tip_rotation_at(u[0], u[1])).reshape(3, 3)
    np.testing.assert_allclose(
        rot, kinematics.tip_rotation(u, RIG.arm_length_m), rtol=RTOL, atol=1e-14
    )
    jac = np.array(kernels.tip_jacobian_at(u[0], u[1], RIG.arm_length_m)).reshape(3, 2)
    np.testing.assert_allclose(
        jac, kinematics.tip_jacobian(u, RIG.arm_length_m), rtol=RTOL, atol=1e-14
    )


@SETTINGS
@given(bending(), component, component)
def test_coriolis_matrix_and_observer_terms_match_numpy(
    u: np.ndarray, du0: float, du1: float
) -> None:
    du = np.array([du0, du1])
    expected = MODEL.coriolis_matrix(u, du)
    got = np.array(kernels.coriolis_matrix_at(u[0], u[1], du0, du1, FRACTIONS, MASSES, PARAMS))
    scale = 1e-13 * (1.0 + float(np.max(np.abs(expected))))
    np.testing.assert_allclose(got.reshape(2, 2), expected, rtol=RTOL, atol=scale)
    p0, p1, b0, b1 = kernels.momentum_and_beta(u[0], u[1], du0, du1, FRACTIONS, MASSES, PARAMS)
    p = MODEL.mass_matrix(u) @ du
    beta = MODEL.gravity_vector(u) + MODEL.elastic_force(u, du) - expected.T @ du
    np.testing.assert_allclose([p0, p1], p, rtol=RTOL, atol=1e-15)
    np.testing.assert_allclose([b0, b1], beta, rtol=1e-11, atol=1e-12 * (1 + np.abs(beta).max()))


torques = st.one_of(
    st.floats(-2.0, 2.0, allow_nan=False),
    st.sampled_from([0.0, -0.0, 1e-300, 1e101, -1e120, 1e308]),
)


@SETTINGS
@given(torques, torques)
def test_allocation_matches_numpy(tau0: float, tau1: float) -> None:
    expected = TensionAllocator(RIG).allocate([tau0, tau1])
    out = np.zeros(kernels.OUT_SIZE)
    scale = kernels.allocate_into(tau0, tau1, ALLOC, out)
    tensions = out[kernels.OUT_TENSIONS : kernels.OUT_TENSIONS + 4]
    np.testing.assert_allclose(tensions, expected.tensions_n, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(
        out[kernels.OUT_TORQUE : kernels.OUT_TORQUE + 2], expected.torque_nm, rtol=1e-10, atol=1e-13
    )
    np.testing.assert_allclose(
        out[kernels.OUT_SERVO : kernels.OUT_SERVO + 4], tensions * RIG.pulley_radius_m, rtol=RTOL
    )
    np.testing.assert_allclose(scale, expected.scale, rtol=RTOL)
    assert (scale < 1.0) == expected.saturated


@SETTINGS
@given(bending(), st.lists(st.floats(0.0, 60.0), min_size=4, max_size=4), st.sampled_from([0, 1]))
def test_servo_positions_match_numpy(u: np.ndarray, tensions: list[float], preload: int) -> None:
    installed = RIG.cable_pretension_n * preload
    t = np.asarray(tensions)
    expected = servo_commands('position', u, t, RIG, installed_tension_n=installed)
    out = np.zeros(4)
    kernels.servo_positions_into(
        u[0], u[1], t, ALLOC, RIG.max_bending_rad, RIG.cable_stiffness_n_per_m, installed, out
    )
    np.testing.assert_allclose(out, expected, rtol=RTOL, atol=1e-12)


@SETTINGS
@given(
    st.sampled_from(['lowpass', 'notch', 'none']),
    st.floats(1.0, 45.0),
    st.booleans(),
    st.integers(0, 2**31 - 1),
)
def test_state_filter_compiled_matches_numpy(kind: str, f_hz: float, lead: bool, seed: int) -> None:
    reference = StateFilter(kind, f_hz, 0.7, 100.0, lead=lead)
    compiled = StateFilter(kind, f_hz, 0.7, 100.0, lead=lead)
    rng = np.random.default_rng(seed)
    out_u = np.zeros(2)
    out_du = np.zeros(2)
    if seed % 2:
        u0, du0 = rng.normal(size=2), rng.normal(size=2)
        reference.reset(u0, du0)
        compiled.reset(u0, du0)
    for _ in range(50):
        u = rng.normal(size=2) * 0.5
        du = rng.normal(size=2) * 3.0
        eu, edu = reference.apply(u, du)
        compiled.apply_into(u, du, out_u, out_du)
        np.testing.assert_allclose(out_u, eu, rtol=RTOL, atol=1e-13)
        np.testing.assert_allclose(out_du, edu, rtol=RTOL, atol=1e-13)


def test_biquad_compiled_rejects_nan_and_keeps_its_state() -> None:
    f = Biquad.lowpass(15.0, 100.0, 2)
    y = np.zeros(2)
    f.apply_into(np.array([1.0, 2.0]), y)
    np.testing.assert_allclose(y, [1.0, 2.0])  # primed in steady state at the first sample
    with pytest.raises(ValueError, match='NaN'):
        f.apply_into(np.array([math.nan, 0.0]), y)
    g = Biquad.lowpass(15.0, 100.0, 2)
    g.apply(np.array([1.0, 2.0]))
    f.apply_into(np.array([0.5, 0.0]), y)
    np.testing.assert_allclose(y, g.apply(np.array([0.5, 0.0])), rtol=RTOL)
    s = StateFilter('lowpass', 15.0, 0.7, 100.0)
    with pytest.raises(ValueError, match='du'):
        s.apply_into(np.zeros(2), np.array([0.0, math.inf]), np.zeros(2), np.zeros(2))


# ------------------------------------------------------------------ the stateful controllers
def _compare(a: ControlOutput, b: ControlOutput, where: str) -> None:
    assert a.saturated == b.saturated, where
    for name in ('torque_nm', 'tensions_n', 'servo_torques_nm'):
        np.testing.assert_allclose(
            getattr(b, name), getattr(a, name), rtol=SEQ_RTOL, atol=SEQ_ATOL, err_msg=where
        )
    assert a.debug.keys() <= b.debug.keys(), where
    for key, value in a.debug.items():
        if isinstance(value, bool):
            assert b.debug[key] == value, f'{where}: {key}'
        else:
            expected = np.asarray(value, dtype=np.float64)
            scale = SEQ_ATOL * (1.0 + float(np.max(np.abs(expected))))
            np.testing.assert_allclose(
                np.asarray(b.debug[key]),
                expected,
                rtol=SEQ_RTOL,
                atol=scale,
                err_msg=f'{where}: {key}',
            )


def _sequence(seed: int, steps: int, extreme: bool) -> list[tuple[Any, ...]]:
    """Inputs of a run: a wandering pose, noise, IMU on/off, jittered periods, edge values."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-0.4, 0.4, 2) * (0.0 if seed % 5 == 0 else 1.0)  # some runs start at u = 0
    t = 0.0
    rows = []
    for k in range(steps):
        dt = 0.01 * (1.0 + 0.2 * rng.uniform(-1.0, 1.0))
        t += dt if k % 17 else dt * 30.0  # an occasional long gap (observer's period fallback)
        du = rng.normal(size=2) * 0.5
        u = u + dt * du
        ur = 0.3 * np.array([math.sin(2.0 * t), math.cos(1.3 * t)])
        dur = 0.3 * np.array([2.0 * math.cos(2.0 * t), -1.3 * math.sin(1.3 * t)])
        ddur = rng.normal(size=2)
        imu = None if k % 7 == 3 else np.array([0.0, 0.0, 9.81]) + rng.normal(size=3)
        um = u + 1e-3 * rng.normal(size=2)
        if extreme and k % 11 == 5:
            # beyond every envelope: huge rates, poses, accelerations, IMU values
            um = rng.normal(size=2) * 1e6
            du = rng.normal(size=2) * 1e200
            ddur = np.array([1e300, -1e300])
            imu = np.array([1e9, -1e9, 0.0])
        if k % 13 == 6:
            um = np.zeros(2)  # exactly straight (theta -> 0)
            ur = np.array([1e-9, 0.0])
        rows.append((t, um, du, ur, dur, ddur, imu, dt))
    return rows


def _run_pair(make: Any, seed: int, steps: int, extreme: bool, reset: bool) -> None:
    reference = make(False)
    compiled = make(True)
    rows = _sequence(seed, steps, extreme)
    if reset:
        reference.reset(rows[0][1], rows[0][2])
        compiled.reset(rows[0][1], rows[0][2])
    for k, row in enumerate(rows):
        if k == steps // 2 and seed % 3 == 0:  # a mid-run restart
            reference.reset(row[1], row[2])
            compiled.reset(row[1], row[2])
        _compare(reference.step(*row), compiled.step(*row), f'seed {seed} step {k}')


gains_ritsmc = st.sampled_from(
    [
        RitsmcGains(),
        RitsmcGains.conservative(),
        RitsmcGains(observer_gain=0.0, vibration_damping_n_s_per_m=0.0),
        RitsmcGains(lambda_a=0.5, adapt_step=200.0, phi_max=5.0, reaching_horizon_s=0.05),
        RitsmcGains(c1=0.0, c2=0.0, k1=0.0, k2=0.0, sliding_gain=0.0, integral_limit_rad_s=0.1),
    ]
)


@SEQ_SETTINGS
@given(gains_ritsmc, st.integers(0, 10_000), st.booleans(), st.booleans())
def test_ado_ritsmc_compiled_equals_numpy_over_sequences(
    gains: RitsmcGains, seed: int, extreme: bool, reset: bool
) -> None:
    _run_pair(lambda c: AdoRitsmcController(RIG, gains, compiled=c), seed, 120, extreme, reset)


@SEQ_SETTINGS
@given(
    st.sampled_from([FntsmcGains(), FntsmcGains(k1=2.0, k2=0.5, g1=2.0, g2=1.5, eta2=0.0)]),
    st.integers(0, 10_000),
    st.booleans(),
)
def test_fntsmc_compiled_equals_numpy_over_sequences(
    gains: FntsmcGains, seed: int, extreme: bool
) -> None:
    _run_pair(lambda c: FntsmcController(RIG, gains, compiled=c), seed, 60, extreme, True)


def test_step_into_writes_the_same_as_step() -> None:
    a = AdoRitsmcController(RIG)
    b = AdoRitsmcController(RIG)
    out = np.full(kernels.OUT_SIZE, np.nan)
    for row in _sequence(3, 30, False):
        expected = a.step(*row)
        b.step_into(out, *row)
        np.testing.assert_array_equal(
            out[kernels.OUT_TENSIONS : kernels.OUT_TENSIONS + 4], expected.tensions_n
        )
        np.testing.assert_array_equal(
            out[kernels.OUT_TORQUE : kernels.OUT_TORQUE + 2], expected.torque_nm
        )
        assert bool(out[kernels.OUT_SATURATED]) == expected.saturated
        np.testing.assert_array_equal(
            b.debug_array[kernels.DBG_D_HAT : kernels.DBG_D_HAT + 2],
            expected.debug['disturbance_estimate'],
        )


@pytest.mark.parametrize('cls', [AdoRitsmcController, FntsmcController])
def test_compiled_input_checking(cls: Any) -> None:
    ctrl = cls(RIG)
    ok = (0.0, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), None, 0.01)
    ctrl.step(*ok)
    cases = [
        (0, math.nan, 't_s'),
        (7, math.inf, 'dt_s'),
        (7, 0.0, 'dt_s'),
        (1, np.array([math.nan, 0.0]), 'u'),
        (2, np.array([0.0, math.inf]), 'du'),
        (3, [0.0, math.nan], 'u_ref'),
        (4, np.array([math.nan, 1.0]), 'du_ref'),
        (5, np.array([0.0, -math.inf]), 'ddu_ref'),
        (6, np.array([0.0, 0.0, math.nan]), 'tip_accel'),
        (1, np.zeros(3), 'shape'),
        (6, np.zeros(2), 'shape'),
    ]
    for index, value, match in cases:
        args = list(ok)
        args[index] = value
        with pytest.raises(ValueError, match=match):
            ctrl.step(*args)
    out = ctrl.step(0.02, [0.1, 0.0], (0.0, 0.0), [0.0, 0.0], [0, 0], [0, 0], [0, 0, 9.8], 0.01)
    assert np.all(np.isfinite(out.tensions_n))  # lists, tuples and ints are taken as before


# ------------------------------------------------------------------ state-age policy
POLICY = StateAgePolicy.for_period(0.01, hard_age_s=0.05)


def test_state_age_weight_below_inside_and_above_the_bounds() -> None:
    assert POLICY.soft_age_s == pytest.approx(0.02)
    for age in (-1.0, 0.0, 0.005, 0.02):
        assert POLICY.weight(age) == 1.0
    assert POLICY.weight(0.035) == pytest.approx(0.5)
    assert POLICY.weight(0.0499) == pytest.approx((0.05 - 0.0499) / 0.03)
    for age in (0.05, 0.051, 10.0, math.inf, math.nan):
        assert POLICY.weight(age) == 0.0
    assert POLICY.assess(100.035, 100.0)[1] == pytest.approx(0.5)
    assert POLICY.assess(100.035, 100.0)[0] == pytest.approx(0.035)


@given(st.floats(-0.1, 0.2), st.floats(-0.1, 0.2))
def test_state_age_weight_is_monotone(a: float, b: float) -> None:
    lo, hi = min(a, b), max(a, b)
    assert 0.0 <= POLICY.weight(hi) <= POLICY.weight(lo) <= 1.0


def test_state_age_blend_is_exactly_the_hold_at_the_bound() -> None:
    active = np.array([1.0, -2.0, 0.3, 4.0])
    hold = np.array([0.1, 0.2, 0.3, 0.4])
    out = np.zeros(4)
    POLICY.blend_into(out, active, hold, POLICY.weight(0.05))
    np.testing.assert_array_equal(out, hold)
    POLICY.blend_into(out, active, hold, POLICY.weight(0.01))
    np.testing.assert_array_equal(out, active)
    POLICY.blend_into(out, active, hold, POLICY.weight(0.035))
    np.testing.assert_allclose(out, 0.5 * (active + hold), rtol=1e-12)
    # the blend moves monotonically from the command to the hold as the state ages
    previous = active.copy()
    for age in np.linspace(0.02, 0.05, 31):
        POLICY.blend_into(out, active, hold, POLICY.weight(float(age)))
        assert np.all(np.abs(out - hold) <= np.abs(previous - hold) + 1e-15)
        previous = out.copy()


@pytest.mark.parametrize(
    ('soft', 'hard'), [(0.05, 0.05), (0.06, 0.05), (-0.01, 0.05), (0.0, math.inf), (math.nan, 1.0)]
)
def test_state_age_policy_rejects_bad_bounds(soft: float, hard: float) -> None:
    with pytest.raises(ValueError, match='state age'):
        StateAgePolicy(soft, hard)


def test_warm_up_leaves_the_controller_state_alone() -> None:
    rows = _sequence(11, 20, False)
    for make in (lambda: AdoRitsmcController(RIG), lambda: FntsmcController(RIG)):
        a = make()
        b = make()
        for k, row in enumerate(rows):
            if k == 10:
                b.warm_up()
            _compare(a.step(*row), b.step(*row), f'step {k}')
    f = StateFilter('lowpass', 15.0, 0.7, 100.0)
    g = StateFilter('lowpass', 15.0, 0.7, 100.0)
    out = np.zeros(2), np.zeros(2)
    f.apply_into(np.ones(2), np.ones(2), *out)
    g.apply_into(np.ones(2), np.ones(2), *out)
    f.warm_up()
    u = np.array([0.3, 0.1])
    np.testing.assert_array_equal(f.apply(u, u)[0], g.apply(u, u)[0])


@SETTINGS
@given(
    st.integers(1, 8),
    st.booleans(),
    st.booleans(),
    st.integers(0, 2**31 - 1),
)
def test_reference_sample_into_matches_numpy(
    n: int, with_du: bool, with_ddu: bool, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    times = 10.0 + np.cumsum(rng.uniform(0.01, 0.5, n))
    reference = SampledReference(
        times,
        rng.uniform(-0.5, 0.5, (n, 2)),
        rng.normal(size=(n, 2)) if with_du else None,
        rng.normal(size=(n, 2)) if with_ddu else None,
    )
    out = np.zeros(6)
    probes = np.concatenate(
        [times, rng.uniform(times[0] - 1.0, times[-1] + 1.0, 20), [times[0] - 1e-12]]
    )
    for t in probes:
        expected = np.concatenate(reference.sample(float(t)))
        reference.sample_into(float(t), out)
        np.testing.assert_allclose(out, expected, rtol=RTOL, atol=1e-12, err_msg=f't = {t}')
    with pytest.raises(ValueError, match='t_s'):
        reference.sample_into(math.nan, out)


@SETTINGS
@given(bending(), st.sampled_from([0, 1]))
def test_hold_command_matches_numpy(u: np.ndarray, preload: int) -> None:
    """The safe-hold command: static nominal load -> tensions -> servo angles and torques."""
    from contiro_control.allocation import position_commands

    installed = RIG.cable_pretension_n * preload
    theta = float(np.linalg.norm(u))
    uc = u * (RIG.max_bending_rad / theta) if theta > RIG.max_bending_rad else u
    static = MODEL.gravity_vector(uc) + MODEL.elastic_force(uc, np.zeros(2))
    tensions = TensionAllocator(RIG).allocate(static).tensions_n
    angles = np.zeros(4)
    efforts = np.zeros(4)
    kernels.hold_command_into(
        u[0], u[1], FRACTIONS, MASSES, PARAMS, ALLOC, RIG.max_bending_rad,
        RIG.cable_stiffness_n_per_m, installed, np.zeros(kernels.OUT_SIZE), angles, efforts,
    )  # fmt: skip
    expected = position_commands(uc, RIG, tensions, installed_tension_n=installed)
    np.testing.assert_allclose(angles, expected, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(efforts, tensions * RIG.pulley_radius_m, rtol=RTOL, atol=1e-14)
