"""Live retunes of the control core: ``set_gains`` of both laws and ``StateFilter.retuned``.

A retune mid-run must (a) change what the compiled step uses (its gain array equals that of a
controller built with the new gains), (b) keep the compiled and numpy paths in step (the numpy
code is the oracle), (c) keep the state: no step in the disturbance estimate, the filter output
continuous.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from contiro_control import kernels
from contiro_control.controller import ControlOutput, StateFilter
from contiro_control.fntsmc import FntsmcController, FntsmcGains
from contiro_control.ritsmc import AdoRitsmcController, RitsmcGains
from contiro_model.rig import load_rig

RIG = load_rig()


def _sequence(seed: int, steps: int) -> list[tuple[object, ...]]:
    """Step inputs of a run: a wandering pose and reference, noise, IMU on and off."""
    rng = np.random.default_rng(seed)
    u = np.array([0.1, -0.05])
    rows: list[tuple[object, ...]] = []
    t = 0.0
    for k in range(steps):
        t += 0.01
        du = rng.normal(size=2) * 0.3
        u = u + 0.01 * du
        ur = 0.2 * np.array([np.sin(2.0 * t), np.cos(1.3 * t)])
        dur = 0.2 * np.array([2.0 * np.cos(2.0 * t), -1.3 * np.sin(1.3 * t)])
        imu = None if k % 5 == 2 else np.array([0.0, 0.0, 9.81]) + rng.normal(size=3)
        rows.append((t, u + 1e-3 * rng.normal(size=2), du, ur, dur, rng.normal(size=2), imu, 0.01))
    return rows


def _compare(a: ControlOutput, b: ControlOutput, where: str) -> None:
    """Compiled ``b`` against the numpy oracle ``a`` (to rounding, as test_kernels)."""
    for name in ('torque_nm', 'tensions_n', 'servo_torques_nm'):
        np.testing.assert_allclose(
            getattr(b, name), getattr(a, name), rtol=1e-9, atol=1e-9, err_msg=where
        )
    for key in ('disturbance_estimate', 'phi_hat', 'sliding'):
        np.testing.assert_allclose(b.debug[key], a.debug[key], rtol=1e-9, atol=1e-9, err_msg=key)


RETUNED = RitsmcGains(
    c1=300.0,
    c2=25.0,
    k1=5.0,
    k2=2.0,
    terminal_ratio=1.4,
    reaching_linear_gain=4.0,
    sliding_gain=2.0,
    observer_gain=3.0,
    adapt_step=50.0,
    adapt_leakage_per_s=1.0,
    phi_max=0.5,
    lambda_a=0.7,
    reaching_horizon_s=0.1,
    vibration_damping_n_s_per_m=1.5,
    vibration_highpass_hz=2.0,
    vibration_integrator_hz=3.0,
)


def test_ritsmc_retune_matches_a_fresh_build_and_keeps_the_paths_together() -> None:
    compiled = AdoRitsmcController(RIG, RitsmcGains.conservative())
    oracle = AdoRitsmcController(RIG, RitsmcGains.conservative(), compiled=False)
    rows = _sequence(7, 120)
    compiled.reset(rows[0][1], rows[0][2])
    oracle.reset(rows[0][1], rows[0][2])
    for k, row in enumerate(rows):
        if k == 60:
            before = compiled.debug_array[kernels.DBG_D_HAT : kernels.DBG_D_HAT + 2].copy()
            compiled.set_gains(RETUNED)
            oracle.set_gains(RETUNED)
            fresh = AdoRitsmcController(RIG, RETUNED)
            np.testing.assert_array_equal(
                np.delete(compiled._gains_k, kernels.RG_PHI0),
                np.delete(fresh._gains_k, kernels.RG_PHI0),
            )
            assert compiled._state_k[kernels.RS_PHI] <= RETUNED.phi_max
            # the estimate d^ = z + G p is unchanged by the new G
            st = compiled._state_k
            est = st[kernels.RS_Z : kernels.RS_Z + 2] + 3.0 * st[kernels.RS_P : kernels.RS_P + 2]
            np.testing.assert_allclose(est, before, rtol=1e-12, atol=1e-12)
        _compare(oracle.step(*row), compiled.step(*row), f'step {k}')


def test_ritsmc_retune_changes_the_command() -> None:
    a = AdoRitsmcController(RIG, RitsmcGains.conservative())
    b = AdoRitsmcController(RIG, RitsmcGains.conservative())
    rows = _sequence(11, 40)
    for ctl in (a, b):
        ctl.reset(rows[0][1], rows[0][2])
    for k, row in enumerate(rows):
        if k == 20:
            b.set_gains(dataclasses.replace(RitsmcGains.conservative(), c1=900.0))
        ta, tb = a.step(*row).torque_nm, b.step(*row).torque_nm
        if k < 20:
            np.testing.assert_array_equal(ta, tb)
    assert not np.array_equal(ta, tb)


def test_fntsmc_retune_matches_a_fresh_build() -> None:
    new = FntsmcGains(k1=2.0, k2=0.5, g1=2.5, g2=1.5, eta1=5.0, eta2=1.0)
    law = FntsmcController(RIG)
    oracle = FntsmcController(RIG, compiled=False)
    for k, row in enumerate(_sequence(3, 40)):
        if k == 20:
            law.set_gains(new)
            oracle.set_gains(new)
            np.testing.assert_array_equal(law._gains_k, FntsmcController(RIG, new)._gains_k)
        _compare(oracle.step(*row), law.step(*row), f'step {k}')


@pytest.mark.parametrize(
    ('kind', 'new_kind', 'f_hz', 'lead'),
    [
        ('lowpass', 'lowpass', 8.0, True),
        ('lowpass', 'notch', 30.0, False),
        ('lowpass', 'none', 15.0, True),
        ('none', 'lowpass', 15.0, True),
    ],
)
def test_filter_retune_continues_from_the_output(
    kind: str, new_kind: str, f_hz: float, lead: bool
) -> None:
    """On a constant input the retuned filter's output does not step at all (its lead acts on
    the filtered rate, 0 here); then it behaves as the new filter."""
    old = StateFilter(kind, 15.0, 0.7, 100.0, lead=True)
    u, du = np.array([0.2, -0.1]), np.zeros(2)
    uf, duf = np.zeros(2), np.zeros(2)
    for _ in range(200):
        old.apply_into(u, du, uf, duf)
    new = old.retuned(new_kind, f_hz, 0.7, 100.0, lead=lead)
    assert (new.kind, new.frequency_hz, new.lead) == (new_kind, f_hz, lead)
    nf, ndf = np.zeros(2), np.zeros(2)
    new.apply_into(u, du, nf, ndf)
    np.testing.assert_allclose(nf, uf, atol=1e-12)
    # a step input: the retuned filter now answers as a fresh filter of the new kind
    step = np.array([0.3, 0.0])
    fresh = StateFilter(new_kind, f_hz, 0.7, 100.0, lead=lead)
    fresh.reset(u, du)
    ff, fdf = np.zeros(2), np.zeros(2)
    for _ in range(5):
        new.apply_into(step, du, nf, ndf)
        fresh.apply_into(step, du, ff, fdf)
    np.testing.assert_allclose(nf, ff, atol=1e-9)


def test_filter_retune_refuses_bad_settings() -> None:
    old = StateFilter('lowpass', 15.0, 0.7, 100.0)
    with pytest.raises(ValueError, match='filter frequency'):
        old.retuned('lowpass', 60.0, 0.7, 100.0)
    with pytest.raises(ValueError, match='filter kind'):
        old.retuned('median', 10.0, 0.7, 100.0)
