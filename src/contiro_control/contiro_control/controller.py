"""Common controller interface and helpers for the ROS-free control core.

Every joint-space controller (ADO-RITSMC, FNTSMC) implements :class:`Controller`: it receives the
measured bending vector ``u`` and rate ``du`` (contract coordinates, rad and rad/s), the reference
``u_ref, du_ref, ddu_ref`` and optionally the tip IMU acceleration, and returns a
:class:`ControlOutput` with the generalized torque actually commanded, the four cable tensions
and the servo torques, all finite and inside the rig limits.

Input policy. NaN or inf anywhere raises ``ValueError`` (a controller must never turn garbage
into a command). Finite but physically absurd values are accepted and *clipped to an envelope*
before they enter the model (bending vectors to ``|u| <= rig.max_bending_rad``, rates to
``max_rate_rad_s``, reference accelerations to ``max_accel_rad_s2``); the commanded torque is
then limited by the tension allocation. So any finite input gives a finite, in-limit command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_control.allocation import TensionAllocator, servo_torques_from_tensions
from contiro_model.rig import RigParameters

FloatArray = NDArray[np.float64]

__all__ = [
    'ControlOutput',
    'Controller',
    'Envelope',
    'as_vector',
    'check_dt',
    'check_time',
    'clip_norm',
    'finish_output',
    'sig',
]


@dataclass(frozen=True)
class ControlOutput:
    """One control step's result.

    ``torque_nm`` (2,) generalized torque produced by ``tensions_n`` (after saturation),
    ``tensions_n`` (4,) cable tensions in ``[rig.cable_pretension_n, rig.cable_max_tension_n]``,
    ``servo_torques_nm`` (4,) ``= tensions * rig.pulley_radius_m``, ``saturated`` True if the
    requested torque had to be scaled down, ``debug`` a dict of diagnostics (always contains
    ``'sliding'`` (2,), ``'disturbance_estimate'`` (2,) [N m], ``'phi_hat'`` float,
    ``'saturated'`` bool and ``'torque_requested_nm'`` (2,)).
    """

    torque_nm: FloatArray
    tensions_n: FloatArray
    servo_torques_nm: FloatArray
    saturated: bool
    debug: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """Joint-space tracking controller in bending-vector coordinates."""

    def reset(self, u: ArrayLike, du: ArrayLike) -> None:
        """Re-initialise internal states (integrals, observers, filters) at the pose ``u, du``."""
        ...

    def step(
        self,
        t_s: float,
        u: ArrayLike,
        du: ArrayLike,
        u_ref: ArrayLike,
        du_ref: ArrayLike,
        ddu_ref: ArrayLike,
        tip_accel_m_s2: ArrayLike | None,
        dt_s: float,
    ) -> ControlOutput:
        """One control period: measurements at ``t_s``, command held for ``dt_s`` seconds."""
        ...


@dataclass(frozen=True)
class Envelope:
    """Clipping envelope for finite inputs (see module docstring)."""

    max_bending_rad: float
    max_rate_rad_s: float = 50.0
    max_accel_rad_s2: float = 1.0e4

    def bend(self, u: FloatArray) -> FloatArray:
        return clip_norm(u, self.max_bending_rad)

    def rate(self, du: FloatArray) -> FloatArray:
        return clip_norm(du, self.max_rate_rad_s)

    def accel(self, ddu: FloatArray) -> FloatArray:
        return clip_norm(ddu, self.max_accel_rad_s2)


def sig(x: FloatArray, a: float) -> FloatArray:
    """``sig^a(x) = |x|^a sign(x)`` elementwise (real for fractional ``a``; 0 at 0 for a > 0)."""
    out: FloatArray = np.sign(x) * np.abs(x) ** a
    return out


def clip_norm(x: FloatArray, limit: float) -> FloatArray:
    """Scale ``x`` (2,) down to Euclidean norm ``limit`` if it is longer (direction kept)."""
    n = float(np.linalg.norm(x))
    if n <= limit:
        return x
    out: FloatArray = x * (limit / n)
    return out


def as_vector(value: ArrayLike, name: str, size: int = 2) -> FloatArray:
    """``value`` as a finite float (size,) array, else ValueError naming ``name``."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f'{name} must have shape ({size},), got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} contains NaN or inf: {arr}')
    # Huge finite values overflow squares and norms; cap them far beyond any envelope.
    return np.clip(arr, -1.0e150, 1.0e150)


def check_dt(dt_s: float) -> float:
    dt = float(dt_s)
    if not math.isfinite(dt) or dt <= 0.0:
        raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
    return dt


def check_time(t_s: float) -> float:
    t = float(t_s)
    if not math.isfinite(t):
        raise ValueError(f't_s must be finite, got {t_s!r}')
    return t


def finish_output(
    torque_request_nm: FloatArray,
    allocator: TensionAllocator,
    rig: RigParameters,
    debug: dict[str, Any],
) -> ControlOutput:
    """Allocate a (2,) torque request to tensions and servo torques; fill common debug keys.

    A non-finite request (it cannot happen for finite, enveloped inputs, but is guarded) is
    replaced by zero torque (pretension only) and flagged in ``debug['fault']``.
    """
    request = np.asarray(torque_request_nm, dtype=np.float64)
    fault = not bool(np.all(np.isfinite(request)))
    if fault:
        request = np.zeros(2)
    result = allocator.allocate(request)
    servo = servo_torques_from_tensions(result.tensions_n, rig)
    debug = dict(debug)
    debug['torque_requested_nm'] = request
    debug['saturated'] = result.saturated
    debug['fault'] = fault
    return ControlOutput(
        torque_nm=result.torque_nm,
        tensions_n=result.tensions_n,
        servo_torques_nm=servo,
        saturated=result.saturated,
        debug=debug,
    )
