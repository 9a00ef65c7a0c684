"""What the adaptive disturbance observer contributes: Table 4's disturbance suppression measured
two ways, with the ADO on and off (issue 15), ROS-free, on the mock's plants.

One run holds the arm at ``hold_u`` (ADO-RITSMC, the graph's arm state through
``pipeline.EncoderArmState``, servo goals in ``actuation`` mode) while a scripted tip force acts
from ``disturbance_start_s`` on: a sinusoid of ``frequency_hz`` or a step (a payload-like load),
``amplitude_n`` along world y (across the bending plane of the default pose). Figures, each over
the disturbance window and each from a disturbed run and the undisturbed run of the same seed:

* **estimate suppression** ``1 - rms(d - dd^) / rms(d)``: ``d = J(u)^T F`` is the generalized
  force of the injected tip force (``kinematics.tip_jacobian`` at the measured pose, the sign
  of ``ado``'s ``Q ddu + N = tau + d``), ``dd^`` what the injection changed in the ADO's
  estimate (disturbed minus undisturbed). For the observer's ``d(d^)/dt = G (d - d^)``
  (eq. ADO-2) the value for a sinusoid is ``1 - w / sqrt(w^2 + G^2)`` (``w = 2 pi f``):
  :func:`first_order_estimate_suppression`. In position actuation the servo loops and the
  cable springs also push back on the arm, and that force reaches the estimate as well.
* **closed-loop suppression** ``1 - rms(D_on) / rms(D_off)``: ``D`` is the tip's deviation
  caused by the injection (disturbed minus undisturbed tip, 3-D), ``on`` with the ADO's
  compensation (``lambda_a = 1``), ``off`` without it (``lambda_a = 0``; the estimate still runs).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from contiro_bringup.pipeline import EncoderArmState
from contiro_control.allocation import measured_generalized_torque, servo_commands
from contiro_control.controller import StateFilter
from contiro_control.ritsmc import AdoRitsmcController, RitsmcGains
from contiro_mock_hardware.disturbances import ForceWindow, SinusoidalForce
from contiro_mock_hardware.mock_rig import MockRig, Scenario
from contiro_model import kinematics
from contiro_model.rig import RigParameters, load_rig, read_ros_params_yaml

FloatArray = NDArray[np.float64]

__all__ = [
    'APPLIED_TORQUES',
    'DisturbanceConfig',
    'DisturbanceRun',
    'closed_loop_suppression',
    'estimate_suppression',
    'first_order_estimate_suppression',
    'run_disturbance',
]

KINDS = ('sine', 'step', 'none')
#: What the ADO takes as the torque applied over the last period: the law's own command, or the
#: one the cables exerted as the rig measures it (``allocation.measured_generalized_torque``
#: from the servos' present positions and the cable encoders), which models the servo loop.
APPLIED_TORQUES = ('commanded', 'measured')
SERVO_STEP_RAD = 2.0 * math.pi / 4096  # MX-64 present position: 4096 steps per turn


@dataclass(frozen=True)
class DisturbanceConfig:
    """One run. ``kind`` in KINDS; ``observer_gain_per_s`` G [1/s] (None: the rig's);
    ``lambda_a`` the ADO compensation (1 on, 0 off); ``applied_torque`` in APPLIED_TORQUES; times
    [s], force [N], pose [rad]."""

    physics: str = 'cc'
    actuation: str = 'position'
    applied_torque: str = 'commanded'
    lambda_a: float = 1.0
    observer_gain_per_s: float | None = None
    kind: str = 'sine'
    frequency_hz: float = 1.0
    amplitude_n: float = 0.3
    hold_u: tuple[float, float] = (0.4, 0.0)
    duration_s: float = 7.0
    disturbance_start_s: float = 2.0
    seed: int = 0
    control_rate_hz: float = 100.0
    config_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f'kind must be one of {KINDS}, got {self.kind!r}')
        if self.physics not in ('cc', 'mujoco'):
            raise ValueError(f"physics must be 'cc' or 'mujoco', got {self.physics!r}")
        if self.actuation not in ('position', 'torque'):
            raise ValueError(f"actuation must be 'position' or 'torque', got {self.actuation!r}")
        if self.applied_torque not in APPLIED_TORQUES:
            raise ValueError(
                f'applied_torque must be one of {APPLIED_TORQUES}, got {self.applied_torque!r}'
            )
        if not self.duration_s > self.disturbance_start_s >= 0.0:
            raise ValueError('need duration_s > disturbance_start_s >= 0')
        for name in ('frequency_hz', 'amplitude_n', 'control_rate_hz'):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f'{name} must be finite and > 0, got {value!r}')

    def undisturbed(self) -> DisturbanceConfig:
        return dataclasses.replace(self, kind='none')


@dataclass(frozen=True)
class DisturbanceRun:
    """Series of one run at the control instants: ``time_s`` (T,), ``tip_m`` (T, 3) true tip,
    ``d_injected_nm`` (T, 2) the injected force as a generalized force, ``d_hat_nm`` (T, 2) the
    ADO's estimate."""

    config: DisturbanceConfig
    time_s: FloatArray
    tip_m: FloatArray
    d_injected_nm: FloatArray
    d_hat_nm: FloatArray

    @property
    def window(self) -> NDArray[np.bool_]:
        """The control instants inside the disturbance window (its first second dropped for a
        step, whose transient is not a steady suppression)."""
        start = self.config.disturbance_start_s + (1.0 if self.config.kind == 'step' else 0.0)
        out: NDArray[np.bool_] = self.time_s >= start
        return out


def _rms(x: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.sum(x * x, axis=-1))))


def first_order_estimate_suppression(frequency_hz: float, gain_per_s: float) -> float:
    """``1 - |e/d|`` for a sinusoid through ``d(d^)/dt = G (d - d^)``: ``1 - w / sqrt(w^2+G^2)``."""
    w = 2.0 * math.pi * frequency_hz
    return 1.0 - w / math.hypot(w, gain_per_s)


def estimate_suppression(disturbed: DisturbanceRun, undisturbed: DisturbanceRun) -> float:
    """``1 - rms(d - dd^) / rms(d)`` over the disturbed run's window (module docstring)."""
    m = disturbed.window
    d = disturbed.d_injected_nm[m]
    change = disturbed.d_hat_nm[m] - undisturbed.d_hat_nm[m]
    return 1.0 - _rms(d - change) / _rms(d)


def closed_loop_suppression(
    on: DisturbanceRun,
    on_undisturbed: DisturbanceRun,
    off: DisturbanceRun,
    off_undisturbed: DisturbanceRun,
) -> tuple[float, float, float]:
    """``(1 - rms(D_on)/rms(D_off), rms(D_on), rms(D_off))`` [-, m, m] (module docstring)."""
    m = on.window
    d_on = _rms(on.tip_m[m] - on_undisturbed.tip_m[m])
    d_off = _rms(off.tip_m[m] - off_undisturbed.tip_m[m])
    return 1.0 - d_on / d_off, d_on, d_off


def run_disturbance(config: DisturbanceConfig, rig: RigParameters | None = None) -> DisturbanceRun:
    """Run ``config`` (module docstring) and return its series."""
    rig = rig or load_rig()
    base = config.config_dir or Path(__file__).resolve().parents[3] / 'config'
    observer_params = read_ros_params_yaml(base / 'observer.yaml')
    mock = MockRig(
        rig,
        Scenario(initial_u=config.hold_u),
        serial=False,
        physics=config.physics,
        seed=config.seed,
    )
    plant = mock.plant
    t0, t1 = config.disturbance_start_s, config.duration_s + 1.0
    force = (0.0, config.amplitude_n, 0.0)
    if config.kind == 'sine':
        plant.add_disturbance(SinusoidalForce(t0, t1, force, config.frequency_hz))
    elif config.kind == 'step':
        plant.add_disturbance(ForceWindow(t0, force, t1))
    gains = dataclasses.replace(
        RitsmcGains.conservative(),
        lambda_a=config.lambda_a,
        observer_gain=config.observer_gain_per_s,
    )
    law = AdoRitsmcController(rig, gains)
    dt = 1.0 / config.control_rate_hz
    plant_steps = max(1, round(dt / plant.config.dt_s))
    state_filter = StateFilter('lowpass', 15.0, 1.0 / math.sqrt(2.0), config.control_rate_hz)
    arm_state = EncoderArmState(plant, rig, observer_params)
    u_ref = np.asarray(config.hold_u, dtype=np.float64)
    zero = np.zeros(2)
    steps = round(config.duration_s / dt)
    time_s = np.empty(steps)
    tip_m = np.empty((steps, 3))
    d_injected = np.empty((steps, 2))
    d_hat = np.empty((steps, 2))
    for k in range(steps):
        t = k * dt
        u_now, du_now = arm_state.sample(t)
        u_meas, du_meas = state_filter.apply(u_now, du_now)
        if k == 0:
            law.reset(u_meas, du_meas)
        elif config.applied_torque == 'measured':
            servo = np.array([m[0] for m in plant.servo_measurements()])
            law.set_applied_torque(
                measured_generalized_torque(
                    np.round(servo / SERVO_STEP_RAD) * SERVO_STEP_RAD,
                    arm_state.last_angles_rad,
                    rig,
                    installed_tension_n=rig.cable_pretension_n,
                )
            )
        out = law.step(t, u_meas, du_meas, u_ref, zero, zero, plant.imu_reading()[0], dt)
        goals = servo_commands(
            config.actuation,
            u_meas,
            out.tensions_n,
            rig,
            installed_tension_n=rig.cable_pretension_n,
        )
        for i in range(4):
            plant.set_servo_command(i, config.actuation, float(goals[i]))
        plant.steps(plant_steps)
        state = plant.state
        time_s[k] = plant.time_s
        tip_m[k] = state.tip_position_m
        jacobian = kinematics.tip_jacobian(u_now, rig.arm_length_m)
        d_injected[k] = jacobian.T @ state.tip_force_n
        d_hat[k] = law.debug_dict()['disturbance_estimate']
    mock.close()
    return DisturbanceRun(config, time_s, tip_m, d_injected, d_hat)
