"""Closed-loop tests of ADO-RITSMC (and the FNTSMC comparison) on the nominal model.

Plant: ``NominalDynamics`` of a rig whose masses (disks, backbone, payload) are 20 % larger
than the controller's nominal model, plus an external generalized disturbance (step +
sinusoids). The controller runs at the rig's 100 Hz, the plant is integrated with RK4 at
2 ms under the zero-order-held torque. The lumped disturbance seen by the nominal model is
``d = Q^ ddu + N^ - tau`` with the plant's true acceleration.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_control.controller import Controller, ControlOutput
from contiro_control.fntsmc import FntsmcController
from contiro_control.ritsmc import (
    AdoRitsmcController,
    RitsmcGains,
    implicit_reaching,
    lyapunov_value,
    terminal_exponents,
)
from contiro_model import metrics
from contiro_model.dynamics import NominalDynamics
from contiro_model.references import blend_from, o_trajectory
from contiro_model.rig import RigParameters, load_rig

RIG = load_rig()
DT = 0.01
SUB = 5
U_REF = np.array([0.3, -0.2])
NOMINAL = NominalDynamics(RIG)


def _heavier(rig: RigParameters, factor: float) -> RigParameters:
    return dataclasses.replace(
        rig,
        disk_mass_kg=rig.disk_mass_kg * factor,
        backbone_mass_kg=rig.backbone_mass_kg * factor,
        payload_kg=rig.payload_kg * factor,
    )


PLANT = NominalDynamics(_heavier(RIG, 1.2))


def d_ext(t: float) -> np.ndarray:
    """External disturbance [N m]: steps + 1 Hz / 0.7 Hz sinusoids."""
    return np.array([0.03, -0.02]) + 0.02 * np.array(
        [math.sin(2 * math.pi * 1.0 * t), math.cos(2 * math.pi * 0.7 * t)]
    )


RefFn = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


def hold(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return U_REF, np.zeros(2), np.zeros(2)


def simulate(
    ctrl: Controller,
    u0: np.ndarray,
    ref: RefFn,
    duration_s: float,
    kick: tuple[float, np.ndarray] | None = None,
) -> dict[str, Any]:
    u = np.asarray(u0, dtype=float).copy()
    du = np.zeros(2)
    ctrl.reset(u, du)
    rec: dict[str, list[Any]] = {k: [] for k in ('t', 'e', 'd', 'dh', 'tau', 'out', 'w')}
    for k in range(round(duration_s / DT)):
        t = k * DT
        if kick is not None and k == round(kick[0] / DT):
            du = du + kick[1]
        ur, dur, ddur = ref(t)
        out = ctrl.step(t, u, du, ur, dur, ddur, None, DT)
        tau = out.torque_nm
        acc = PLANT.forward_dynamics(u, du, tau + d_ext(t))
        d_lumped = NOMINAL.inverse_dynamics(u, du, acc) - tau
        dh = out.debug['disturbance_estimate']
        rec['t'].append(t)
        rec['e'].append(u - ur)
        rec['d'].append(d_lumped)
        rec['dh'].append(dh)
        rec['tau'].append(tau)
        rec['out'].append(out)
        rec['w'].append(np.linalg.solve(NOMINAL.mass_matrix(u), d_lumped - dh))
        for j in range(SUB):
            u, du = PLANT.rk4_step(u, du, tau + d_ext(t + j * DT / SUB), DT / SUB)
    res: dict[str, Any] = {k: np.array(v) for k, v in rec.items() if k != 'out'}
    res['out'] = rec['out']
    return res


@pytest.fixture(scope='module')
def ritsmc_run() -> dict[str, Any]:
    return simulate(AdoRitsmcController(RIG), U_REF + np.array([0.1, 0.0]), hold, 1.2)


@pytest.fixture(scope='module')
def fntsmc_run() -> dict[str, Any]:
    return simulate(FntsmcController(RIG), U_REF + np.array([0.1, 0.0]), hold, 1.2)


def test_controllers_satisfy_protocol() -> None:
    assert isinstance(AdoRitsmcController(RIG), Controller)
    assert isinstance(FntsmcController(RIG), Controller)


def test_terminal_exponents() -> None:
    a1, a2 = terminal_exponents(5.0 / 3.0)
    assert a2 == pytest.approx(0.6)
    assert a2 == pytest.approx(2 * a1 / (1 + a1))
    assert 0.0 < a1 < 1.0
    for bad in (1.0, 2.0, 0.5, float('nan')):
        with pytest.raises(ValueError, match='terminal_ratio'):
            terminal_exponents(bad)


def test_implicit_reaching_law() -> None:
    # outside the layer: -kappa (K1 s + K s/|s|); inside: -s / T_r (no switching)
    s = np.array([3.0, -4.0])
    sdot, phi = implicit_reaching(s, 10.0, 5.0, 0.02)
    kappa = 1.0 / (1.0 + 0.02 * 10.0)
    np.testing.assert_allclose(sdot, -kappa * (10.0 * s + 5.0 * s / 5.0))
    assert phi == pytest.approx(0.1)
    small = np.array([0.03, 0.04])
    sdot_in, _ = implicit_reaching(small, 10.0, 5.0, 0.02)
    np.testing.assert_allclose(sdot_in, -small / 0.02)


def test_sliding_variable_starts_at_zero(ritsmc_run: dict[str, Any]) -> None:
    first: ControlOutput = ritsmc_run['out'][0]
    np.testing.assert_allclose(first.debug['sliding'], 0.0, atol=1e-15)


def test_finite_time_convergence_within_paper_window(ritsmc_run: dict[str, Any]) -> None:
    t, e = ritsmc_run['t'], ritsmc_run['e']
    assert np.linalg.norm(e[0]) == pytest.approx(0.1)
    tc = metrics.convergence_time(t, e, 1e-3)  # 1 mrad = 1 % of the initial error
    assert 0.1 <= tc <= 0.5, tc
    assert metrics.convergence_time(t, e, 2e-3) <= tc
    assert metrics.steady_state_error(t, e, 0.3) < 1e-4


@pytest.mark.parametrize('e0', [np.array([0.0, -0.05]), np.array([-0.1, 0.1])])
def test_convergence_from_other_errors(e0: np.ndarray) -> None:
    run = simulate(AdoRitsmcController(RIG), U_REF + e0, hold, 0.8)
    tc = metrics.convergence_time(run['t'], run['e'], 0.01 * float(np.linalg.norm(e0)))
    assert 0.1 <= tc <= 0.5, tc


def test_disturbance_estimate_follows_true_disturbance(ritsmc_run: dict[str, Any]) -> None:
    d, dh = ritsmc_run['d'], ritsmc_run['dh']
    # (ADO-2): d^ is the first-order (G = rig.ado_observer_gain) filtered lumped disturbance
    a = math.exp(-RIG.ado_observer_gain * DT)
    filt = np.zeros_like(d)
    for k in range(1, len(d)):
        filt[k] = a * filt[k - 1] + (1 - a) * 0.5 * (d[k - 1] + d[k])
    tail = slice(30, None)
    assert metrics.disturbance_suppression_ratio(d[tail], filt[tail] - dh[tail]) > 0.98
    assert metrics.disturbance_suppression_ratio(d[tail], d[tail] - dh[tail]) > 0.75


def test_observer_compensation_beats_no_compensation(ritsmc_run: dict[str, Any]) -> None:
    # same controller with the observer switched off (G = 0): larger steady tracking error
    off = simulate(
        AdoRitsmcController(RIG, RitsmcGains(observer_gain=0.0)),
        U_REF + np.array([0.1, 0.0]),
        hold,
        1.2,
    )
    on = ritsmc_run
    sse_off = metrics.steady_state_error(off['t'], off['e'], 0.5)
    sse_on = metrics.steady_state_error(on['t'], on['e'], 0.5)
    assert sse_on < 0.5 * sse_off


def test_lyapunov_decreases_outside_boundary_layer() -> None:
    ctrl = AdoRitsmcController(RIG)
    run = simulate(ctrl, U_REF, hold, 1.0, kick=(0.5, np.array([2.0, -1.0])))
    outs: list[ControlOutput] = run['out']
    kappa = outs[0].debug['kappa']
    k0 = 50
    phi_star = float(np.max(np.linalg.norm(run['w'][k0:], axis=1))) / kappa
    delta = ctrl.gains.adapt_step
    v = [lyapunov_value(o.debug['sliding'], o.debug['phi_hat'], phi_star, delta) for o in outs]
    checked = 0
    for k in range(k0, len(outs) - 1):
        if outs[k].debug['outside_boundary_layer']:
            assert v[k + 1] < v[k], (k, v[k], v[k + 1])
            checked += 1
    assert checked >= 5  # the kick really drove s out of the layer
    assert np.linalg.norm(outs[k0].debug['sliding']) > 10 * outs[k0].debug['boundary_layer']


def test_fntsmc_works_but_chatters_more(
    ritsmc_run: dict[str, Any], fntsmc_run: dict[str, Any]
) -> None:
    t, e = fntsmc_run['t'], fntsmc_run['e']
    # works: the error falls from 100 mrad to a few mrad and stays there
    assert metrics.max_ae(e[t > 0.5]) < 5e-3
    tv_f = metrics.total_variation(fntsmc_run['tau'])
    tv_r = metrics.total_variation(ritsmc_run['tau'])
    assert tv_f > 10.0 * tv_r
    # and tracks worse than ADO-RITSMC in steady state
    assert metrics.steady_state_error(t, e, 0.5) > metrics.steady_state_error(
        ritsmc_run['t'], ritsmc_run['e'], 0.5
    )


def test_o_trajectory_tracking_with_blend() -> None:
    o_ref = o_trajectory(rig=RIG)
    u0 = np.array([0.0, 0.0])
    ref = blend_from(u0, o_ref, 1.0, RIG)

    def fn(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u, du, ddu = ref.sample(np.array(t))
        return u, du, ddu

    run = simulate(AdoRitsmcController(RIG), u0, fn, 2.0)
    e = run['e']
    assert metrics.max_ae(e) < 2e-3
    assert metrics.rmse(e[100:]) < 1e-4
    assert not any(o.saturated for o in run['out'])


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
moderate = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
vec2 = st.one_of(st.tuples(moderate, moderate), st.tuples(finite, finite)).map(np.array)
vec3 = st.one_of(st.none(), st.tuples(finite, finite, finite).map(np.array))


def _assert_in_limits(out: ControlOutput) -> None:
    assert np.all(np.isfinite(out.torque_nm))
    assert np.all(out.tensions_n >= RIG.cable_pretension_n)
    assert np.all(out.tensions_n <= RIG.cable_max_tension_n)
    assert np.all(out.servo_torques_nm <= RIG.servo_torque_limit_nm + 1e-12)
    assert np.all(out.servo_torques_nm >= 0.0)
    for key in ('sliding', 'disturbance_estimate'):
        assert np.all(np.isfinite(out.debug[key]))
    assert math.isfinite(out.debug['phi_hat'])
    assert isinstance(out.debug['saturated'], bool)


@settings(max_examples=40, deadline=None)
@given(
    states=st.lists(st.tuples(vec2, vec2, vec2, vec2, vec2, vec3), min_size=1, max_size=4),
    dt=st.floats(min_value=1e-4, max_value=0.1),
    use_fntsmc=st.booleans(),
)
def test_commands_always_within_limits(
    states: list[tuple[np.ndarray, ...]], dt: float, use_fntsmc: bool
) -> None:
    ctrl: Controller = FntsmcController(RIG) if use_fntsmc else AdoRitsmcController(RIG)
    ctrl.reset(np.zeros(2), np.zeros(2))
    for k, (u, du, ur, dur, ddur, acc) in enumerate(states):
        out = ctrl.step(k * dt, u, du, ur, dur, ddur, acc, dt)
        _assert_in_limits(out)


@pytest.mark.parametrize('cls', [AdoRitsmcController, FntsmcController])
def test_nan_inputs_raise(cls: type) -> None:
    ctrl = cls(RIG)
    ctrl.reset(np.zeros(2), np.zeros(2))
    z = np.zeros(2)
    nan = np.array([np.nan, 0.0])
    with pytest.raises(ValueError, match='u'):
        ctrl.step(0.0, nan, z, z, z, z, None, DT)
    with pytest.raises(ValueError, match='du_ref'):
        ctrl.step(0.0, z, z, z, nan, z, None, DT)
    with pytest.raises(ValueError, match='ddu_ref'):
        ctrl.step(0.0, z, z, z, z, np.array([np.inf, 0.0]), None, DT)
    with pytest.raises(ValueError, match='tip_accel'):
        ctrl.step(0.0, z, z, z, z, z, np.array([0.0, np.nan, 9.8]), DT)
    with pytest.raises(ValueError, match='dt_s'):
        ctrl.step(0.0, z, z, z, z, z, None, 0.0)
    with pytest.raises(ValueError, match='t_s'):
        ctrl.step(float('nan'), z, z, z, z, z, None, DT)
    with pytest.raises(ValueError, match='shape'):
        ctrl.step(0.0, np.zeros(3), z, z, z, z, None, DT)


def test_vibration_term_damps_lateral_tip_velocity() -> None:
    """A 6 Hz lateral tip oscillation gives a generalized acceleration opposing its velocity."""
    ctrl = AdoRitsmcController(RIG)
    z = np.zeros(2)
    ctrl.reset(z, z)
    w = 2 * math.pi * RIG.flex_mode_frequency_hz
    amp = 2.0
    a_v, vel = [], []
    for k in range(300):
        t = k * DT
        acc = np.array([amp * math.sin(w * t), 0.0, 9.80665])  # lateral x + gravity along z
        out = ctrl.step(t, z, z, z, z, z, acc, DT)
        a_v.append(out.debug['vibration_accel_rad_s2'])
        vel.append(-amp / w * math.cos(w * t))  # true lateral velocity of that oscillation
    a_arr = np.array(a_v)[100:, 0]
    v_arr = np.array(vel)[100:]
    corr = float(np.corrcoef(a_arr, v_arr)[0, 1])
    assert corr < -0.8  # opposes the tip velocity (at u = 0 the tip x axis is world x)
    assert np.max(np.abs(np.array(a_v)[100:, 1])) < 1e-9
    # a constant (gravity-like) lateral component is rejected by the high-pass
    ctrl.reset(z, z)
    for k in range(300):
        out = ctrl.step(k * DT, z, z, z, z, z, np.array([3.0, -2.0, 9.0]), DT)
    assert np.linalg.norm(out.debug['vibration_accel_rad_s2']) < 1e-3
    # without IMU data the term fades out
    for k in range(300, 600):
        out = ctrl.step(k * DT, z, z, z, z, z, None, DT)
    assert np.linalg.norm(out.debug['vibration_accel_rad_s2']) < 1e-6


def test_conservative_preset_is_valid_and_converges_slower() -> None:
    gains = RitsmcGains.conservative()
    assert gains.reaching_horizon_s == pytest.approx(0.3)
    run = simulate(AdoRitsmcController(RIG, gains), U_REF + np.array([0.1, 0.0]), hold, 1.2)
    tc = metrics.convergence_time(run['t'], run['e'], 2e-3)
    assert 0.5 < tc < 1.0, tc


def test_a_measured_applied_torque_replaces_the_command_in_the_observer() -> None:
    """set_applied_torque: the next ADO update uses the given torque, in the kernel and in the
    numpy reference alike; without it the law's own command is used."""
    rig = load_rig()
    u, du, zero = np.array([0.3, -0.1]), np.array([0.05, 0.0]), np.zeros(2)
    dt = rig.control_period_s

    def run(compiled: bool, applied: np.ndarray | None) -> np.ndarray:
        law = AdoRitsmcController(rig, compiled=compiled)
        law.reset(u, du)
        law.step(0.0, u, du, u, zero, zero, None, dt)
        if applied is not None:
            law.set_applied_torque(applied)
        out = law.step(dt, u + dt * du, du, u, zero, zero, None, dt)
        return np.asarray(out.debug['disturbance_estimate'], dtype=np.float64)

    measured = np.array([0.4, -0.3])
    for compiled in (True, False):
        assert not np.allclose(run(compiled, measured), run(compiled, None))
    np.testing.assert_allclose(run(True, measured), run(False, measured), rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError):
        AdoRitsmcController(rig).set_applied_torque([math.nan, 0.0])
