"""Servo-to-encoder calibration of the arm's bending (ROS-free, sample stamps as time).

Why: the servo shaft angles mapped through the cable model (paper eq. (2)-(3)) are not the
bending. Between the servo and the arm each cable stretches under its tension and the
pretension is taken up, so the servo-derived bending ``u_s`` over-reads the true one; on the
mock rig in position actuation by ~40 % (0.70 rad where the encoders read 0.49 rad, measured in
the sim graph). Fed raw after an encoder loss, that bias steps /arm/state by 0.2-0.45 rad and
the controller closes its loop on the wrong pose (the arm swung to ~1 rad on an O path of
~0.7 rad). The stretch is close to linear in the tensions, and the tensions the controller asks
for are close to affine in the bending, so

    u_enc ~= G u_s + b        (G (2, 2), b (2,))

holds to a few mrad over the workspace. :class:`ServoCalibration` fits ``G, b`` by recursive
least squares with exponential forgetting (time constant ``time_constant_s``) on pairs taken
while both streams are live: every encoder sample against the servo bending interpolated to
its stamp. The fit starts at ``G = I, b = 0`` with a weak prior (``initial_variance``
1000): ``G = I`` is ~40 % wrong, and the residual test below cannot see a prior that still
pulls the fit in a direction the arm's path hardly excites. With a prior of 1, 3.7 s of an arc
of the observer test's path left ``G`` half-way to ``I`` in such a direction (data information
0.75 there against the prior's 1): trusted at a 0.011 rad residual, 0.11 rad off further along
the path (0.16 rad at the 95th percentile of 200 random phases of that path); with 1000 the
worst of those phases is 0.011 rad off from 2 s of pairs on. The covariance is capped (trace
``max_variance`` 10^4, above the prior's 3000), so a still arm (no excitation) cannot wind it
up without bound, and a direction it stopped exciting long ago is re-learnt as fast as at the
start. :attr:`trusted` says whether the corrected servo stream
may drive the arm: at least ``min_pairs`` pairs and an a-priori residual RMS at most
``max_residual_rad``, the RMS forgetting with ``residual_time_constant_s`` (short, so that it
tells how good the fit is now; it starts averaging after ``min_pairs // 2`` pairs, so the fit's
own start-up transient does not count). Once trusted, a pair whose residual exceeds
``outlier_gate_rad`` (a corrupted frame that passed its checksum, a glitch of either stream)
does not move the fit (counted in :attr:`outliers`) but counts in the residual RMS as a
residual of ``outlier_gate_rad``, so a
lasting disagreement ends the trust instead of being learnt in one sample. While the encoders
are gone the fit is frozen (no pairs).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = ['ServoCalibration']


class ServoCalibration:
    """Affine map servo-derived bending -> encoder bending (module docstring)."""

    def __init__(
        self,
        *,
        time_constant_s: float = 30.0,
        max_residual_rad: float = 0.03,
        min_pairs: int = 200,
        max_pair_gap_s: float = 0.02,
        residual_time_constant_s: float = 1.0,
        outlier_gate_rad: float = 0.1,
        initial_variance: float = 1000.0,
        max_variance: float = 10000.0,
    ) -> None:
        for name, value in (
            ('time_constant_s', time_constant_s),
            ('max_residual_rad', max_residual_rad),
            ('max_pair_gap_s', max_pair_gap_s),
            ('residual_time_constant_s', residual_time_constant_s),
            ('outlier_gate_rad', outlier_gate_rad),
            ('initial_variance', initial_variance),
            ('max_variance', max_variance),
        ):
            if not (math.isfinite(float(value)) and float(value) > 0.0):
                raise ValueError(f'{name} must be finite and > 0, got {value!r}')
        if int(min_pairs) < 1:
            raise ValueError(f'min_pairs must be >= 1, got {min_pairs!r}')
        self.time_constant_s = float(time_constant_s)
        self.max_residual_rad = float(max_residual_rad)
        self.min_pairs = int(min_pairs)
        self.max_pair_gap_s = float(max_pair_gap_s)
        self.residual_time_constant_s = float(residual_time_constant_s)
        self.outlier_gate_rad = float(outlier_gate_rad)
        self.initial_variance = float(initial_variance)
        self.max_variance = float(max_variance)
        self.reset()

    def reset(self) -> None:
        """Forget the fit (back to ``G = I, b = 0``, untrusted)."""
        # theta (3, 2): u_enc^T = [u_s^T, 1] theta, i.e. theta = [G^T; b^T].
        self.theta = np.vstack([np.eye(2), np.zeros((1, 2))])
        self.covariance = self.initial_variance * np.eye(3)
        self.pairs = 0
        self.outliers = 0
        self.residual_ms_rad2 = 0.0
        self._prev: tuple[float, FloatArray] | None = None
        self._last: tuple[float, FloatArray] | None = None
        self._t_fit_s = -math.inf

    # ------------------------------------------------------------------ inputs
    def observe_servo(self, t_s: float, u_servo: ArrayLike) -> None:
        """A finite servo-derived bending (2,) [rad] stamped ``t_s`` [s] (raw, uncorrected)."""
        u = np.array(u_servo, dtype=np.float64).reshape(2)
        if not (math.isfinite(float(t_s)) and np.all(np.isfinite(u))):
            return
        if self._last is not None and t_s <= self._last[0]:
            return
        self._prev, self._last = self._last, (float(t_s), u)

    def observe_encoder(self, t_s: float, u_encoder: ArrayLike) -> bool:
        """A finite encoder bending (2,) [rad] at ``t_s`` [s]: one RLS step if a servo sample
        pairs with it and it is not an outlier (returns ``True``)."""
        y = np.asarray(u_encoder, dtype=np.float64).reshape(2)
        t = float(t_s)
        if not (math.isfinite(t) and np.all(np.isfinite(y))) or t <= self._t_fit_s:
            return False
        us = self._servo_at(t)
        if us is None:
            return False
        x = np.array([us[0], us[1], 1.0])
        dt = t - self._t_fit_s if math.isfinite(self._t_fit_s) else 0.0
        lam = math.exp(-min(dt, self.time_constant_s) / self.time_constant_s)
        lam_r = math.exp(-min(dt, self.residual_time_constant_s) / self.residual_time_constant_s)
        residual = y - x @ self.theta
        e2 = float(residual @ residual)
        if self.trusted and e2 > self.outlier_gate_rad**2:
            self.outliers += 1
            # clipped: one glitch must not end the trust, a lasting disagreement must
            gated = self.outlier_gate_rad**2
            self.residual_ms_rad2 = lam_r * self.residual_ms_rad2 + (1.0 - lam_r) * gated
            self._t_fit_s = t
            return False
        px = self.covariance @ x
        gain = px / (lam + float(x @ px))
        self.theta += np.outer(gain, residual)
        cov = (self.covariance - np.outer(gain, px)) / lam
        cov = 0.5 * (cov + cov.T)
        trace = float(np.trace(cov))
        if trace > self.max_variance:  # no excitation: do not let the covariance wind up
            cov *= self.max_variance / trace
        self.covariance = cov
        if self.pairs < self.min_pairs // 2:
            # warm-up: the fit's own transient is not what the trust test should average
            self.residual_ms_rad2 = e2
        else:
            self.residual_ms_rad2 = lam_r * self.residual_ms_rad2 + (1.0 - lam_r) * e2
        self.pairs += 1
        self._t_fit_s = t
        return True

    # ------------------------------------------------------------------ outputs
    def correct_into(self, u_servo: FloatArray, out: FloatArray) -> None:
        """``out = G u_servo + b`` (both (2,), ``out`` may be ``u_servo``)."""
        th = self.theta
        x0, x1 = float(u_servo[0]), float(u_servo[1])
        out[0] = th[0, 0] * x0 + th[1, 0] * x1 + th[2, 0]
        out[1] = th[0, 1] * x0 + th[1, 1] * x1 + th[2, 1]

    def correct(self, u_servo: ArrayLike) -> FloatArray:
        """``G u_servo + b`` (2,) [rad]."""
        out = np.zeros(2)
        self.correct_into(np.asarray(u_servo, dtype=np.float64).reshape(2), out)
        return out

    @property
    def residual_rms_rad(self) -> float:
        """Forgetting RMS of the a-priori residual ``|u_enc - (G u_s + b)|`` [rad]."""
        return math.sqrt(self.residual_ms_rad2)

    @property
    def trusted(self) -> bool:
        """Whether the corrected servo stream may drive the arm (module docstring)."""
        return self.pairs >= self.min_pairs and self.residual_rms_rad <= self.max_residual_rad

    @property
    def gain(self) -> FloatArray:
        """``G`` (2, 2) (a copy)."""
        out: FloatArray = self.theta[:2, :].T.copy()
        return out

    @property
    def bias_rad(self) -> FloatArray:
        """``b`` (2,) [rad] (a copy)."""
        out: FloatArray = self.theta[2, :].copy()
        return out

    # ------------------------------------------------------------------ internals
    def _servo_at(self, t: float) -> FloatArray | None:
        """Servo bending at ``t``: interpolated between the two latest samples when they
        bracket it, else the nearest one if within ``max_pair_gap_s``."""
        last, prev = self._last, self._prev
        if last is None:
            return None
        if prev is not None and prev[0] <= t <= last[0]:
            w = (t - prev[0]) / (last[0] - prev[0])
            out: FloatArray = (1.0 - w) * prev[1] + w * last[1]
            return out
        if abs(t - last[0]) <= self.max_pair_gap_s:
            return last[1]
        return None
