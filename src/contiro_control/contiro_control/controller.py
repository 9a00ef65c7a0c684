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

from contiro_control import kernels as k
from contiro_control.allocation import TensionAllocator, servo_torques_from_tensions
from contiro_model.rig import RigParameters

FloatArray = NDArray[np.float64]

__all__ = [
    'Biquad',
    'ControlOutput',
    'Controller',
    'Envelope',
    'SampledReference',
    'StateAgePolicy',
    'StateFilter',
    'allocation_array',
    'as_vector',
    'check_dt',
    'check_time',
    'clip_norm',
    'finish_output',
    'kernel_step_inputs',
    'kernel_vector',
    'output_from_arrays',
    'raise_input_error',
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


_INPUT_NAMES = ('t_s', 'dt_s', 'u', 'du', 'u_ref', 'du_ref', 'ddu_ref', 'tip_accel')


def kernel_step_inputs(
    u: ArrayLike,
    du: ArrayLike,
    u_ref: ArrayLike,
    du_ref: ArrayLike,
    ddu_ref: ArrayLike,
    tip_accel_m_s2: ArrayLike | None,
    no_imu: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, bool]:
    """The measured and reference inputs of a compiled control step, in the kernels' order:
    ``(u, du, u_ref, du_ref, ddu_ref, imu, has_imu)`` (``no_imu`` (3,) stands in when there is
    no IMU sample). Shapes checked here; finiteness in the kernel."""
    has_imu = tip_accel_m_s2 is not None
    imu = no_imu if tip_accel_m_s2 is None else kernel_vector(tip_accel_m_s2, 'tip_accel', 3)
    return (
        kernel_vector(u, 'u'),
        kernel_vector(du, 'du'),
        kernel_vector(u_ref, 'u_ref'),
        kernel_vector(du_ref, 'du_ref'),
        kernel_vector(ddu_ref, 'ddu_ref'),
        imu,
        has_imu,
    )


def kernel_vector(value: ArrayLike, name: str, size: int = 2) -> FloatArray:
    """``value`` as a contiguous, writeable float64 (size,) array for a kernel (ValueError for
    another shape). Finiteness is checked in the kernel (one pass, no temporaries); an array that
    already fits is passed through without a copy."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape == (size,)
        and value.flags.c_contiguous
        and value.flags.writeable
    ):
        return value
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f'{name} must have shape ({size},), got {arr.shape}')
    return arr


def raise_input_error(code: int, t_s: float, dt_s: float) -> None:
    """The ValueError of the numpy path for a step kernel's input code ``1 + k``."""
    name = _INPUT_NAMES[code - 1]
    if name == 't_s':
        raise ValueError(f't_s must be finite, got {t_s!r}')
    if name == 'dt_s':
        raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
    raise ValueError(f'{name} contains NaN or inf')


def allocation_array(rig: RigParameters) -> FloatArray:
    """The ``alloc`` array of ``kernels`` (radii, tension range, cable directions)."""
    TensionAllocator(rig)  # validates the pairs and the tension range
    beta = np.asarray(rig.cable_angles_rad, dtype=np.float64)
    basis = np.stack([np.cos(beta), np.sin(beta)], axis=-1)
    head = [
        rig.cable_hole_radius_m,
        rig.cable_pretension_n,
        rig.cable_max_tension_n,
        rig.pulley_radius_m,
    ]
    return np.ascontiguousarray(np.concatenate([np.asarray(head), basis.ravel()]))


def output_from_arrays(out: FloatArray, debug: dict[str, Any]) -> ControlOutput:
    """A :class:`ControlOutput` (fresh arrays) from a kernel's ``out`` array and a debug dict."""
    saturated = bool(out[k.OUT_SATURATED] != 0.0)
    debug['saturated'] = saturated
    debug['fault'] = bool(out[k.OUT_FAULT] != 0.0)
    return ControlOutput(
        torque_nm=out[k.OUT_TORQUE : k.OUT_TORQUE + 2].copy(),
        tensions_n=out[k.OUT_TENSIONS : k.OUT_TENSIONS + 4].copy(),
        servo_torques_nm=out[k.OUT_SERVO : k.OUT_SERVO + 4].copy(),
        saturated=saturated,
        debug=debug,
    )


@dataclass(frozen=True)
class StateAgePolicy:
    """Graceful degradation on the age of the measured state (docs/control.md, state age).

    ``age = now - sample stamp`` [s] of the state the controller acts on. Below
    ``soft_age_s`` the command is the control law's (weight 1); between ``soft_age_s`` and
    ``hard_age_s`` it is blended towards holding the last safe command,
    ``cmd = w cmd_law + (1 - w) cmd_hold`` with ``w`` falling linearly from 1 to 0; at or above
    ``hard_age_s`` (and for a non-finite age) ``w = 0``: the state is not acted on, the hold
    command is sent. A negative age (clock skew between the stamping host and this one) counts as
    fresh. ValueError unless ``0 <= soft_age_s < hard_age_s``, both finite.
    """

    soft_age_s: float
    hard_age_s: float

    def __post_init__(self) -> None:
        soft = float(self.soft_age_s)
        hard = float(self.hard_age_s)
        if not (math.isfinite(soft) and math.isfinite(hard) and 0.0 <= soft < hard):
            raise ValueError(
                'state age bounds must be finite with 0 <= soft < hard, got '
                f'soft {self.soft_age_s!r} s, hard {self.hard_age_s!r} s'
            )

    @classmethod
    def for_period(
        cls, control_period_s: float, hard_age_s: float = 0.05, soft_periods: float = 2.0
    ) -> StateAgePolicy:
        """Soft bound ``soft_periods`` control periods, hard bound ``hard_age_s``."""
        return cls(float(soft_periods) * float(control_period_s), float(hard_age_s))

    def weight(self, age_s: float) -> float:
        """Blend weight of the control law's command for a state of age ``age_s`` [s]."""
        age = float(age_s)
        if not age < self.hard_age_s:  # also NaN
            return 0.0
        if age <= self.soft_age_s:
            return 1.0
        return (self.hard_age_s - age) / (self.hard_age_s - self.soft_age_s)

    def assess(self, now_s: float, stamp_s: float) -> tuple[float, float]:
        """``(age_s, weight)`` at the time ``now_s`` of a sample stamped ``stamp_s`` (same clock;
        the caller's clock is the injected one)."""
        age = float(now_s) - float(stamp_s)
        return age, self.weight(age)

    @staticmethod
    def blend_into(out: FloatArray, active: FloatArray, hold: FloatArray, weight: float) -> None:
        """``out = weight * active + (1 - weight) * hold`` in place (exactly ``hold`` at 0,
        exactly ``active`` at 1)."""
        if weight >= 1.0:
            out[:] = active
        elif weight <= 0.0:
            out[:] = hold
        else:
            np.subtract(active, hold, out=out)
            out *= weight
            out += hold


class Biquad:
    """Second-order IIR filter on vector signals sampled at ``sample_rate_hz``: measurement
    conditioning before the control law (not in the paper; see docs/control.md Sec. 11).

    Build it with :meth:`lowpass` or :meth:`notch` (bilinear transform with pre-warping, the
    "RBJ" forms; ``w0 = 2 pi f0 / fs``, ``alpha = sin(w0) / (2 q)``, ``c = cos(w0)``)::

        low-pass:  H(z) = ((1 - c)/2) (1 + 2 z^-1 + z^-2) / D(z)    (q = 1/sqrt(2): Butterworth)
        notch:     H(z) = (1 - 2 c z^-1 + z^-2) / D(z)
        D(z) = (1 + alpha) - 2 c z^-1 + (1 - alpha) z^-2

    Both have unit gain at DC. Why: on the mock the arm's high coupled mode (constant-curvature
    bend against the flexible mode, 25-37 Hz depending on the pose) is visible in the measured
    bending vector; the control law's derivative action feeds it back, and at 100 Hz with the
    sampling and servo delays it is sustained (a limit cycle). Channels are independent;
    ``reset(x)`` starts the filter in steady state at ``x`` (no start transient); the first
    ``apply`` on an unprimed filter does the same. ValueError for ``f0`` outside (0, fs/2),
    ``q <= 0`` or non-finite values.
    """

    def __init__(self, b: tuple[float, float, float], a: tuple[float, float], size: int) -> None:
        self._b = b
        self._a = a
        self._size = int(size)
        self._z1 = np.zeros(self._size)
        self._z2 = np.zeros(self._size)
        self._primed = False
        self._coeffs = np.array([b[0], b[1], b[2], a[0], a[1]], dtype=np.float64)

    @staticmethod
    def _design(centre_hz: float, q: float, sample_rate_hz: float) -> tuple[float, float, float]:
        f0 = float(centre_hz)
        fs = float(sample_rate_hz)
        qq = float(q)
        if not (math.isfinite(fs) and fs > 0.0):
            raise ValueError(f'sample_rate_hz must be finite and > 0, got {sample_rate_hz!r}')
        if not (math.isfinite(f0) and 0.0 < f0 < 0.5 * fs):
            raise ValueError(f'filter frequency must be in (0, {0.5 * fs}) Hz, got {centre_hz!r}')
        if not (math.isfinite(qq) and qq > 0.0):
            raise ValueError(f'filter q must be finite and > 0, got {q!r}')
        w0 = 2.0 * math.pi * f0 / fs
        return math.cos(w0), math.sin(w0) / (2.0 * qq), 1.0 + math.sin(w0) / (2.0 * qq)

    @classmethod
    def lowpass(
        cls, cutoff_hz: float, sample_rate_hz: float, size: int, q: float = 1.0 / math.sqrt(2.0)
    ) -> Biquad:
        """Second-order low-pass (Butterworth for the default ``q``)."""
        c, alpha, a0 = cls._design(cutoff_hz, q, sample_rate_hz)
        k = 0.5 * (1.0 - c) / a0
        return cls((k, 2.0 * k, k), (-2.0 * c / a0, (1.0 - alpha) / a0), size)

    @classmethod
    def notch(cls, centre_hz: float, sample_rate_hz: float, size: int, q: float = 1.0) -> Biquad:
        """Second-order notch (zero at ``centre_hz``, -3 dB width ``centre_hz / q``)."""
        c, alpha, a0 = cls._design(centre_hz, q, sample_rate_hz)
        return cls((1.0 / a0, -2.0 * c / a0, 1.0 / a0), (-2.0 * c / a0, (1.0 - alpha) / a0), size)

    @property
    def primed(self) -> bool:
        """True once the filter has been reset or has seen a sample."""
        return self._primed

    def gain(self, frequency_hz: float, sample_rate_hz: float) -> complex:
        """Frequency response ``H(exp(j 2 pi f / fs))``."""
        w = 2.0 * math.pi * float(frequency_hz) / float(sample_rate_hz)
        z1 = complex(math.cos(w), -math.sin(w))
        b0, b1, b2 = self._b
        a1, a2 = self._a
        return (b0 + b1 * z1 + b2 * z1 * z1) / (1.0 + a1 * z1 + a2 * z1 * z1)

    def reset(self, x: ArrayLike) -> None:
        """Steady state at the constant input ``x`` (size,)."""
        xv = as_vector(x, 'x', self._size)
        _b0, b1, b2 = self._b
        a1, a2 = self._a
        self._z2 = (b2 - a2) * xv
        self._z1 = (b1 - a1) * xv + self._z2
        self._primed = True

    def apply(self, x: ArrayLike) -> FloatArray:
        """Filter one sample (size,) and return the output (direct form II transposed)."""
        xv = as_vector(x, 'x', self._size)
        if not self._primed:
            self.reset(xv)
        b0, b1, b2 = self._b
        a1, a2 = self._a
        y: FloatArray = b0 * xv + self._z1
        self._z1 = b1 * xv - a1 * y + self._z2
        self._z2 = b2 * xv - a2 * y
        return y

    def apply_into(self, x: FloatArray, y: FloatArray) -> None:
        """:meth:`apply` compiled (``kernels.biquad_into``): filter ``x`` (size,) into ``y``
        (size,) without temporaries. ValueError for a non-finite ``x`` (state unchanged)."""
        xv = kernel_vector(x, 'x', self._size)
        if k.biquad_into(xv, self._coeffs, self._z1, self._z2, self._primed, y):
            raise ValueError(f'x contains NaN or inf: {xv}')
        self._primed = True


class SampledReference:
    """A joint-space reference given as samples (a ``trajectory_msgs/JointTrajectory`` in arrays).

    ``times_s`` (N,) strictly increasing, ``u`` (N, 2) [rad], optional ``du`` (N, 2) [rad/s] and
    ``ddu`` (N, 2) [rad/s^2] (None: not given). ``sample(t)`` interpolates: with velocities, a
    cubic Hermite spline in each interval (position and velocity continuous, the velocity is its
    derivative); without, linear in position (velocity = the interval's slope). The acceleration
    is interpolated linearly when given, else it is the Hermite's second derivative (0 for the
    linear case). Before the first sample time the first point is held, after the last the last
    point (velocity and acceleration 0; at the end times themselves the spline is used).
    ValueError (naming the problem) for an empty set, NaN/inf, wrong shapes, times that do not
    strictly increase, or a pose beyond ``max_bending_rad``.
    """

    def __init__(
        self,
        times_s: ArrayLike,
        u: ArrayLike,
        du: ArrayLike | None = None,
        ddu: ArrayLike | None = None,
        max_bending_rad: float = math.inf,
    ) -> None:
        t = np.asarray(times_s, dtype=np.float64)
        if t.ndim != 1 or t.size == 0:
            raise ValueError(f'reference needs at least one sample time, got shape {t.shape}')
        n = t.size

        def table(value: ArrayLike | None, name: str) -> FloatArray | None:
            if value is None:
                return None
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape != (n, 2):
                raise ValueError(f'reference {name} must have shape ({n}, 2), got {arr.shape}')
            if not np.all(np.isfinite(arr)):
                raise ValueError(f'reference {name} contains NaN or inf')
            return arr

        if not np.all(np.isfinite(t)):
            raise ValueError('reference times contain NaN or inf')
        if n > 1 and not np.all(np.diff(t) > 0.0):
            k = int(np.argmin(np.diff(t)))
            raise ValueError(
                f'reference times must strictly increase (sample {k + 1}: {t[k + 1]} s '
                f'after {t[k]} s)'
            )
        pos = table(u, 'positions')
        assert pos is not None
        theta = np.linalg.norm(pos, axis=-1)
        if np.any(theta > max_bending_rad):
            raise ValueError(
                f'reference bending {float(np.max(theta)):.4f} rad exceeds {max_bending_rad} rad'
            )
        self._t = t
        self._u = pos
        self._du = table(du, 'velocities')
        self._ddu = table(ddu, 'accelerations')
        # the compiled sample_into takes arrays for the absent tables too
        self._du_k = np.zeros_like(pos) if self._du is None else np.ascontiguousarray(self._du)
        self._ddu_k = np.zeros_like(pos) if self._ddu is None else np.ascontiguousarray(self._ddu)
        self._u_k = np.ascontiguousarray(pos)
        self._t_k = np.ascontiguousarray(t)

    @property
    def start_s(self) -> float:
        return float(self._t[0])

    @property
    def end_s(self) -> float:
        return float(self._t[-1])

    def sample_into(self, t_s: float, out: FloatArray) -> None:
        """:meth:`sample` compiled (``kernels.reference_sample_into``): ``out`` (6,) gets
        ``[u (2), du (2), ddu (2)]``; no new arrays. ValueError for a non-finite ``t_s``."""
        t = check_time(t_s)
        k.reference_sample_into(
            t, self._t_k, self._u_k, self._du_k, self._ddu_k,
            self._du is not None, self._ddu is not None, out,
        )  # fmt: skip

    def sample(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(u, du, ddu)`` (2,) each at the time ``t_s`` (same clock as ``times_s``)."""
        t = check_time(t_s)
        times = self._t
        if t < times[0] or times.size == 1:
            return self._u[0].copy(), np.zeros(2), np.zeros(2)
        if t > times[-1]:
            return self._u[-1].copy(), np.zeros(2), np.zeros(2)
        k = min(int(np.searchsorted(times, t, side='right')) - 1, times.size - 2)
        h = float(times[k + 1] - times[k])
        x = (t - float(times[k])) / h
        p0 = self._u[k]
        p1 = self._u[k + 1]
        if self._du is None:
            u = p0 + x * (p1 - p0)
            du = (p1 - p0) / h
            dd = np.zeros(2)
        else:
            m0 = self._du[k] * h
            m1 = self._du[k + 1] * h
            x2 = x * x
            x3 = x2 * x
            u = (
                (2 * x3 - 3 * x2 + 1) * p0
                + (x3 - 2 * x2 + x) * m0
                + (-2 * x3 + 3 * x2) * p1
                + (x3 - x2) * m1
            )
            du = (
                (6 * x2 - 6 * x) * p0
                + (3 * x2 - 4 * x + 1) * m0
                + (-6 * x2 + 6 * x) * p1
                + (3 * x2 - 2 * x) * m1
            ) / h
            dd = ((12 * x - 6) * p0 + (6 * x - 4) * m0 + (-12 * x + 6) * p1 + (6 * x - 2) * m1) / (
                h * h
            )
        if self._ddu is not None:
            dd = self._ddu[k] + x * (self._ddu[k + 1] - self._ddu[k])
        return (
            np.asarray(u, dtype=np.float64),
            np.asarray(du, dtype=np.float64),
            np.asarray(dd, dtype=np.float64),
        )


class StateFilter:
    """Measurement conditioning of ``(u, du)`` before the control law (docs/control.md Sec. 11).

    Both are passed through the same :class:`Biquad` (``kind`` ``'lowpass'`` or ``'notch'``,
    ``frequency_hz``, ``q``, at ``sample_rate_hz``); the filtered bending vector is then advanced
    by the filter's low-frequency group delay ``tau_g`` with the filtered rate,
    ``u_c = u_f + tau_g du_f``, which removes the filter's lag on smooth motion (a 15 Hz
    Butterworth delays by 15 ms: 3 mm of tip at 0.2 m/s) while the 25-37 Hz content stays
    attenuated (gain 0.3 at 33 Hz instead of 0.09). ``kind = 'none'``: identity.
    """

    def __init__(
        self, kind: str, frequency_hz: float, q: float, sample_rate_hz: float, lead: bool = True
    ) -> None:
        if kind == 'lowpass':
            self._biquad: Biquad | None = Biquad.lowpass(frequency_hz, sample_rate_hz, 4, q)
        elif kind == 'notch':
            self._biquad = Biquad.notch(frequency_hz, sample_rate_hz, 4, q)
        elif kind == 'none':
            self._biquad = None
        else:
            raise ValueError(f'filter kind must be lowpass, notch or none, got {kind!r}')
        self.kind = kind
        self.frequency_hz = float(frequency_hz)
        self.q = float(q)
        self.lead = bool(lead)
        self._delay = 0.0
        self._x = np.zeros(4)
        self._y = np.zeros(4)
        self._seen = False  # apply_into has filtered a sample since the last reset
        if self._biquad is not None and lead:
            f_probe = 1e-4 * float(sample_rate_hz)
            phase = math.atan2(
                self._biquad.gain(f_probe, sample_rate_hz).imag,
                self._biquad.gain(f_probe, sample_rate_hz).real,
            )
            self._delay = -phase / (2.0 * math.pi * f_probe)

    @property
    def delay_s(self) -> float:
        """Low-frequency group delay compensated on ``u`` [s] (0 without lead or filter)."""
        return self._delay

    def retuned(
        self, kind: str, frequency_hz: float, q: float, sample_rate_hz: float, lead: bool = True
    ) -> StateFilter:
        """A filter with new settings that continues from this one's output (a live change).

        The new filter starts in steady state at this filter's last output before the lead
        (``u_f, du_f``; the last input for ``kind = 'none'``), so the conditioned state does not
        step except by the change of the lead ``(tau_g,new - tau_g,old) du_f``. ValueError for
        settings the constructor refuses (this filter is then unchanged)."""
        new = StateFilter(kind, frequency_hz, q, sample_rate_hz, lead)
        if self._seen and new._biquad is not None:
            source = self._y if self._biquad is not None else self._x
            new._biquad.reset(source)
            new._x[:] = self._x
            new._y[:] = source
            new._seen = True
        elif self._seen:
            new._x[:] = self._x
            new._seen = True
        return new

    def reset(self, u: ArrayLike, du: ArrayLike) -> None:
        """Start in steady state at ``(u, du)``."""
        self._seen = False
        if self._biquad is not None:
            self._biquad.reset(np.concatenate([as_vector(u, 'u'), as_vector(du, 'du')]))

    def apply(self, u: ArrayLike, du: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Conditioned ``(u_c, du_f)`` for one sample."""
        x = np.concatenate([as_vector(u, 'u'), as_vector(du, 'du')])
        if self._biquad is None:
            return x[:2], x[2:]
        y = self._biquad.apply(x)
        out_u: FloatArray = y[:2] + self._delay * y[2:]
        out_du: FloatArray = y[2:]
        return out_u, out_du

    def warm_up(self) -> None:
        """Load (or compile) the filter kernel now, on scratch arrays (state untouched)."""
        z = np.zeros(4)
        k.biquad_into(z, np.zeros(5), z.copy(), z.copy(), False, z.copy())

    def apply_into(
        self, u: FloatArray, du: FloatArray, out_u: FloatArray, out_du: FloatArray
    ) -> None:
        """:meth:`apply` compiled, writing into the preallocated (2,) ``out_u, out_du``.

        ValueError (naming ``u`` or ``du``) for NaN or inf, as :meth:`apply`.
        """
        x = self._x
        x[0] = u[0]
        x[1] = u[1]
        x[2] = du[0]
        x[3] = du[1]
        if self._biquad is None:
            if not np.isfinite(x).all():
                raise ValueError(
                    f'{"u" if not np.isfinite(x[:2]).all() else "du"} contains NaN or inf'
                )
            out_u[:] = x[:2]
            out_du[:] = x[2:]
            self._seen = True
            return
        y = self._y
        try:
            self._biquad.apply_into(x, y)
        except ValueError:
            name = 'u' if not np.isfinite(x[:2]).all() else 'du'
            raise ValueError(f'{name} contains NaN or inf: {x}') from None
        self._seen = True
        out_u[0] = y[0] + self._delay * y[2]
        out_u[1] = y[1] + self._delay * y[3]
        out_du[0] = y[2]
        out_du[1] = y[3]
