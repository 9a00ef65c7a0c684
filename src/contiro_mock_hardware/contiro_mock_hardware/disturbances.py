"""Scripted disturbances for the plant: tip forces, payload steps, parameter perturbations.

These are the "external disturbances", "sudden load variations" and "parameter perturbations"
of the paper's robustness tests (Sec. 3, conclusions 3)), i.e. the lumped ``X`` of paper
eq. (7) seen from the controller. Events are plain frozen dataclasses; ``DisturbanceSchedule``
evaluates the tip force at a time and hands out the one-shot events (payload, parameters)
whose time has come, in time order. The random part (an Ornstein-Uhlenbeck generalized torque
on ``u``) lives in the plant because it draws from the plant's seeded generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    'DisturbanceSchedule',
    'ForceWindow',
    'ImpulseEvent',
    'ParameterPerturbation',
    'PayloadStep',
    'SinusoidalForce',
]


def _vec3(value: ArrayLike, name: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be 3 finite numbers, got {value!r}')
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _time(value: float, name: str) -> float:
    out = float(value)
    if not math.isfinite(out) or out < 0.0:
        raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
    return out


@dataclass(frozen=True)
class ImpulseEvent:
    """Force impulse ``impulse_n_s`` (3,) [N s] at the tip, spread over ``duration_s``.

    Applied as a rectangular force pulse ``impulse / duration`` on ``[t_s, t_s + duration_s)``
    (world frame), e.g. a tap with a hammer.
    """

    t_s: float
    impulse_n_s: tuple[float, float, float]
    duration_s: float = 0.005

    def __post_init__(self) -> None:
        _time(self.t_s, 't_s')
        _vec3(self.impulse_n_s, 'impulse_n_s')
        if not math.isfinite(self.duration_s) or self.duration_s <= 0.0:
            raise ValueError(f'duration_s must be finite and > 0, got {self.duration_s!r}')


@dataclass(frozen=True)
class SinusoidalForce:
    """Tip force ``amplitude_n * sin(2 pi f (t - t_start) + phase)`` on ``[t_start, t_end)``."""

    t_start_s: float
    t_end_s: float
    amplitude_n: tuple[float, float, float]
    frequency_hz: float
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        _time(self.t_start_s, 't_start_s')
        if not self.t_end_s > self.t_start_s:
            raise ValueError('t_end_s must exceed t_start_s')
        _vec3(self.amplitude_n, 'amplitude_n')
        if not math.isfinite(self.frequency_hz) or self.frequency_hz < 0.0:
            raise ValueError(f'frequency_hz must be finite and >= 0, got {self.frequency_hz!r}')
        if not math.isfinite(self.phase_rad):
            raise ValueError('phase_rad must be finite')


@dataclass(frozen=True)
class ForceWindow:
    """Constant tip force ``force_n`` (3,) [N] on ``[t_start_s, t_end_s)`` (end may be inf)."""

    t_start_s: float
    force_n: tuple[float, float, float]
    t_end_s: float = math.inf

    def __post_init__(self) -> None:
        _time(self.t_start_s, 't_start_s')
        _vec3(self.force_n, 'force_n')
        if not self.t_end_s > self.t_start_s:
            raise ValueError('t_end_s must exceed t_start_s')


@dataclass(frozen=True)
class PayloadStep:
    """At ``t_s`` the tip payload becomes ``payload_kg`` (sudden load variation)."""

    t_s: float
    payload_kg: float

    def __post_init__(self) -> None:
        _time(self.t_s, 't_s')
        if not math.isfinite(self.payload_kg) or self.payload_kg < 0.0:
            raise ValueError(f'payload_kg must be finite and >= 0, got {self.payload_kg!r}')


@dataclass(frozen=True)
class ParameterPerturbation:
    """At ``t_s`` scale the plant's parameters relative to their configured values.

    ``stiffness_scale`` multiplies the backbone bending stiffness and the flexible-mode
    stiffness, ``damping_scale`` both damping terms, ``mass_scale`` the disk/backbone masses
    (not the payload), ``friction_scale`` the cable friction coefficient. 1.0 = nominal.
    """

    t_s: float
    stiffness_scale: float = 1.0
    damping_scale: float = 1.0
    mass_scale: float = 1.0
    friction_scale: float = 1.0

    def __post_init__(self) -> None:
        _time(self.t_s, 't_s')
        for name in ('stiffness_scale', 'damping_scale', 'mass_scale', 'friction_scale'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f'{name} must be finite and > 0, got {value!r}')


OneShot = PayloadStep | ParameterPerturbation


@dataclass
class DisturbanceSchedule:
    """All scripted disturbances; ``tip_force(t)`` and ``due(t)`` are queried by the plant."""

    impulses: list[ImpulseEvent] = field(default_factory=list)
    sinusoids: list[SinusoidalForce] = field(default_factory=list)
    windows: list[ForceWindow] = field(default_factory=list)
    one_shots: list[OneShot] = field(default_factory=list)
    # bumped by add/clear, so the compiled plant rebuilds its force arrays only on a change
    revision: int = field(default=0, compare=False)

    def add(self, event: ImpulseEvent | SinusoidalForce | ForceWindow | OneShot) -> None:
        """Add one event of any kind."""
        self.revision += 1
        if isinstance(event, ImpulseEvent):
            self.impulses.append(event)
        elif isinstance(event, SinusoidalForce):
            self.sinusoids.append(event)
        elif isinstance(event, ForceWindow):
            self.windows.append(event)
        else:
            self.one_shots.append(event)
            self.one_shots.sort(key=lambda e: e.t_s)

    def clear(self) -> None:
        """Remove every event."""
        self.revision += 1
        self.impulses.clear()
        self.sinusoids.clear()
        self.windows.clear()
        self.one_shots.clear()

    @property
    def has_forces(self) -> bool:
        """Whether any tip-force event exists (lets the plant skip the force path)."""
        return bool(self.impulses or self.sinusoids or self.windows)

    def tip_force(self, t_s: float) -> FloatArray:
        """Sum of the scripted tip forces (3,) [N] (world frame) at time ``t_s``."""
        force = np.zeros(3)
        for imp in self.impulses:
            if imp.t_s <= t_s < imp.t_s + imp.duration_s:
                force += np.asarray(imp.impulse_n_s) / imp.duration_s
        for sin in self.sinusoids:
            if sin.t_start_s <= t_s < sin.t_end_s:
                arg = 2.0 * math.pi * sin.frequency_hz * (t_s - sin.t_start_s) + sin.phase_rad
                force += np.asarray(sin.amplitude_n) * math.sin(arg)
        for win in self.windows:
            if win.t_start_s <= t_s < win.t_end_s:
                force += np.asarray(win.force_n)
        return force

    def due(self, t_s: float) -> list[OneShot]:
        """Pop and return the one-shot events with ``t_s`` at or before ``t_s``, in order."""
        out: list[OneShot] = []
        while self.one_shots and self.one_shots[0].t_s <= t_s:
            out.append(self.one_shots.pop(0))
        return out
