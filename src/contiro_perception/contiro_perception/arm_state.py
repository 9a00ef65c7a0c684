"""Arm state estimate ``u, du`` from servo/encoder angles and the tip IMU (paper Sec. 2.4).

Paper Sec. 2.4: the STO also "estimates the robot's own motion state from the motion state
feedback". Pipeline (all ROS-free, SI):

1. Cable-side bending vector from the servo shaft angles ``q`` (4,) [rad] by the least-squares
   inverse of paper eq. (3) (``contiro_model.cables.bending_vector_from_servo_angles``), and/or
   from the external encoders, read as cable take-up angles on spools of radius
   ``encoder_pulley_radius_m`` (default: the servo pulley) after subtracting
   ``encoder_offsets_rad``: ``q_equiv = (enc - offset) * r_enc / r_pulley``. When both sources
   are fresh (age <= ``max_source_age_s``) they are blended with ``encoder_weight``.
2. Optional attitude correction (complementary blend): the tip z axis ``t`` (backbone tangent,
   paper eq. (1)) from the IMU orientation gives ``theta = atan2(|t_xy|, t_z)``,
   ``alpha = atan2(t_y, t_x)``, i.e. ``u_imu = theta t_xy / |t_xy|``. The measurement fed to the
   observer is ``(1 - w) u_cable + w u_imu`` with ``w = imu_weight`` (0 = cables only) while the
   IMU sample is fresh. The cable map is biased by cable stretch and friction; the IMU is not,
   but is noisier and needs a yaw reference: ``imu_orientation`` must be world <- IMU (the driver
   aligns the yaw); ``tip_from_imu`` (3, 3) is the IMU mounting rotation (tip <- IMU).
3. ``du`` by the vectorised super-twisting differentiator
   (:class:`~contiro_perception.super_twisting.SuperTwistingDifferentiator`, implicit
   discretisation, gains from ``lipschitz_bound_rad_s2`` >= ``|u''|``).

Servo calibration. With ``calibration`` (a
:class:`~contiro_perception.servo_calibration.ServoCalibration`) every servo-derived bending is
corrected to ``G u_s + b`` before it is blended or fed, and every encoder sample refines the
fit; so the servo stream carries no stretch bias when it must stand in for lost encoders, and
switching between the streams steps the measurement only by the fit's residual.

Every update returns ``True`` if used; non-finite or stale input returns ``False`` and is counted
(``rejected``). A finite cable sample older than the newest one fed (servo and encoder stamps
interleave) is not fed to the observer (``False``) but still kept for the blend of the next
sample. ``accepted`` counts cable samples fed to the observer (IMU samples only correct them).
Before the first sample the state is ``u = du = 0``; outputs are always finite.

Compiled step. With ``compiled=True`` (the default) the cable map (step 1, with the
pseudo-inverse computed once) and the blend plus STO step (steps 2-3) run as numba kernels
(:func:`~contiro_perception.kernels.cable_bending_vector`,
:func:`~contiro_perception.kernels.arm_step`) on preallocated arrays; ``compiled=False`` runs the
numpy code, the oracle of ``test/contiro_perception/test_kernels.py``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from contiro_model import cables
from contiro_model.rig import RigParameters
from contiro_perception import kernels
from contiro_perception.servo_calibration import ServoCalibration
from contiro_perception.super_twisting import SuperTwistingDifferentiator, levant_gains

FloatArray = NDArray[np.float64]

__all__ = [
    'ArmStateEstimator',
    'bending_vector_from_tip_rotation',
    'rotation_from_quaternion_xyzw',
]


def rotation_from_quaternion_xyzw(q: ArrayLike) -> FloatArray:
    """Rotation matrix (3, 3) of a quaternion ``(x, y, z, w)`` (ROS order; normalised here).

    scipy's ``Rotation`` does the algebra (10 us a call here, 8 us for the hand-written form).

    Raises ``ValueError`` for a non-finite or zero quaternion.
    """
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise ValueError(f'quaternion must be finite (4,), got {arr!r}')
    n = float(np.linalg.norm(arr))
    if n < 1e-9:
        raise ValueError('quaternion must be non-zero')
    matrix: FloatArray = Rotation.from_quat(arr / n).as_matrix()
    return matrix


def bending_vector_from_tip_rotation(rotation: ArrayLike) -> FloatArray:
    """Bending vector (..., 2) [rad] whose constant-curvature tip tangent is ``R[..., :, 2]``.

    Inverse of the tangent of paper eq. (1): ``t = (sin th cos al, sin th sin al, cos th)``.
    Torsion about the tangent does not affect the result. ``u = 0`` when ``t`` is vertical.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape[-2:] != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f'rotation must be finite (..., 3, 3), got shape {r.shape}')
    t = r[..., :, 2]
    rho = np.hypot(t[..., 0], t[..., 1])
    theta = np.arctan2(rho, t[..., 2])
    safe = np.where(rho > 1e-12, rho, 1.0)
    scale = np.where(rho > 1e-12, theta / safe, 0.0)
    out: FloatArray = np.stack([scale * t[..., 0], scale * t[..., 1]], axis=-1)
    return out


class ArmStateEstimator:
    """Bending vector ``u`` and rate ``du`` (each (2,)) from the arm's sensors (module doc)."""

    def __init__(
        self,
        rig: RigParameters,
        *,
        lipschitz_bound_rad_s2: float = 20.0,
        imu_weight: float = 0.0,
        encoder_weight: float = 0.5,
        encoder_pulley_radius_m: float | None = None,
        encoder_offsets_rad: ArrayLike = (0.0, 0.0, 0.0, 0.0),
        tip_from_imu: ArrayLike | None = None,
        max_source_age_s: float = 0.05,
        max_coast_s: float = 1.0,
        calibration: ServoCalibration | None = None,
        compiled: bool = True,
    ) -> None:
        for name, value, lo, hi in (
            ('imu_weight', imu_weight, 0.0, 1.0),
            ('encoder_weight', encoder_weight, 0.0, 1.0),
        ):
            if not (math.isfinite(float(value)) and lo <= float(value) <= hi):
                raise ValueError(f'{name} must be in [{lo}, {hi}], got {value!r}')
        if not math.isfinite(float(max_source_age_s)) or float(max_source_age_s) <= 0.0:
            raise ValueError(f'max_source_age_s must be finite and > 0, got {max_source_age_s!r}')
        self.rig = rig
        self.imu_weight = float(imu_weight)
        self.encoder_weight = float(encoder_weight)
        self.max_source_age_s = float(max_source_age_s)
        if not math.isfinite(float(max_coast_s)) or float(max_coast_s) < 0.0:
            raise ValueError(f'max_coast_s must be finite and >= 0, got {max_coast_s!r}')
        self.max_coast_s = float(max_coast_s)
        r_enc = rig.pulley_radius_m if encoder_pulley_radius_m is None else encoder_pulley_radius_m
        if not math.isfinite(float(r_enc)) or float(r_enc) <= 0.0:
            raise ValueError(f'encoder_pulley_radius_m must be > 0, got {r_enc!r}')
        self.encoder_scale = float(r_enc) / rig.pulley_radius_m
        off = np.asarray(encoder_offsets_rad, dtype=np.float64)
        if off.shape != (4,) or not np.all(np.isfinite(off)):
            raise ValueError(f'encoder_offsets_rad must be finite (4,), got {off!r}')
        self.encoder_offsets_rad = off.copy()  # refilled in place by retune
        rot = np.eye(3) if tip_from_imu is None else np.asarray(tip_from_imu, dtype=np.float64)
        if rot.shape != (3, 3) or not np.all(np.isfinite(rot)):
            raise ValueError('tip_from_imu must be a finite (3, 3) rotation')
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
            raise ValueError('tip_from_imu must be orthonormal')
        self.tip_from_imu = rot
        self._diff = SuperTwistingDifferentiator(lipschitz_bound_rad_s2, (2,))
        self._started = False
        self._t_s = -math.inf
        self._t_query_s = -math.inf
        self._servo: tuple[float, FloatArray] | None = None
        self._encoder: tuple[float, FloatArray] | None = None
        self._imu: tuple[float, FloatArray] | None = None
        self.accepted = 0
        self.rejected = 0
        # Compiled path: A^+ once (2, 4) and the latest cable samples in place (NaN: none yet).
        self.compiled = bool(compiled)
        self._cable_pinv = np.ascontiguousarray(
            cables.bending_vector_from_cable_changes(np.eye(4), rig).T
        )
        self._no_offsets = np.zeros(4)
        self._u_servo = np.zeros(2)
        self._u_encoder = np.zeros(2)
        self._t_servo_s = math.nan
        self._t_encoder_s = math.nan
        self._no_imu = np.zeros(2)
        #: servo -> encoder bending calibration (fitted while both streams are live; applied to
        #: every servo sample), or None: servo samples are used as the cable map gives them
        self.calibration = calibration
        self._u_servo_raw = np.zeros(2)

    # ------------------------------------------------------------------ live tuning
    TUNABLE = (
        'lipschitz_bound_rad_s2',
        'imu_weight',
        'encoder_weight',
        'encoder_pulley_radius_m',
        'encoder_offsets_rad',
        'max_source_age_s',
        'max_coast_s',
    )

    def retune(self, **params: object) -> None:
        """Change tuning while running (names in ``TUNABLE``, same meaning and bounds as the
        constructor's; ``encoder_pulley_radius_m=None`` is the rig's pulley). The state is
        kept. Everything is checked before anything is applied (``ValueError`` /
        ``TypeError``); the arrays the compiled steps read are refilled in place."""
        unknown = sorted(set(params) - set(self.TUNABLE))
        if unknown:
            raise TypeError(f'ArmStateEstimator cannot retune {", ".join(unknown)}')
        checked: dict[str, object] = {}
        for name in ('imu_weight', 'encoder_weight'):
            if name in params:
                value = float(params[name])  # type: ignore[arg-type]
                if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                    raise ValueError(f'{name} must be in [0, 1], got {params[name]!r}')
                checked[name] = value
        if 'max_source_age_s' in params:
            value = float(params['max_source_age_s'])  # type: ignore[arg-type]
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'max_source_age_s must be finite and > 0, got {value!r}')
            checked['max_source_age_s'] = value
        if 'max_coast_s' in params:
            value = float(params['max_coast_s'])  # type: ignore[arg-type]
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'max_coast_s must be finite and >= 0, got {value!r}')
            checked['max_coast_s'] = value
        if 'encoder_pulley_radius_m' in params:
            raw = params['encoder_pulley_radius_m']
            r_enc = self.rig.pulley_radius_m if raw is None else float(raw)  # type: ignore[arg-type]
            if not (math.isfinite(r_enc) and r_enc > 0.0):
                raise ValueError(f'encoder_pulley_radius_m must be > 0, got {raw!r}')
            checked['encoder_scale'] = r_enc / self.rig.pulley_radius_m
        if 'encoder_offsets_rad' in params:
            off = np.asarray(params['encoder_offsets_rad'], dtype=np.float64)
            if off.shape != (4,) or not np.all(np.isfinite(off)):
                raise ValueError(f'encoder_offsets_rad must be finite (4,), got {off!r}')
            checked['encoder_offsets_rad'] = off
        if 'lipschitz_bound_rad_s2' in params:
            bound = np.asarray(params['lipschitz_bound_rad_s2'], dtype=np.float64)
            if bound.shape not in ((), (2,)):
                raise ValueError(f'lipschitz_bound_rad_s2 must be a scalar or (2,), got {bound!r}')
            checked['gains'] = levant_gains(bound)
        for name, item in checked.items():
            if name == 'encoder_offsets_rad':
                self.encoder_offsets_rad[:] = np.asarray(item)
            elif name == 'gains':
                gains: tuple[FloatArray, FloatArray] = item  # type: ignore[assignment]
                self._diff.lambda1[:] = gains[0]
                self._diff.lambda2[:] = gains[1]
            else:
                setattr(self, name, item)

    @property
    def lipschitz_gains(self) -> tuple[FloatArray, FloatArray]:
        """The arm STO's gains ``(lambda1, lambda2)`` (2,) in use (copies)."""
        return self._diff.lambda1.copy(), self._diff.lambda2.copy()

    # ------------------------------------------------------------------ inputs
    def update_servo_angles(self, t_s: float, servo_angles_rad: ArrayLike) -> bool:
        """Servo shaft angles (4,) [rad] stamped ``t_s`` [s]."""
        q = self._finite4(servo_angles_rad, 'servo_angles_rad')
        if q is None or not math.isfinite(float(t_s)):
            self.rejected += 1
            return False
        if self.compiled:
            kernels.cable_bending_vector(
                q,
                self._no_offsets,
                1.0,
                self._cable_pinv,
                self.rig.pulley_radius_m,
                self._u_servo_raw,
            )
            if not kernels.all_finite(self._u_servo_raw):
                self._t_servo_s = math.nan
                self.rejected += 1
                return False
            self._calibrate_servo(float(t_s), self._u_servo_raw, self._u_servo)
            self._t_servo_s = float(t_s)
            return self._feed_compiled(float(t_s))
        u = self._cable_sample(q)
        if u is None:
            self._servo = None
            self.rejected += 1
            return False
        self._calibrate_servo(float(t_s), u, u)
        self._servo = (float(t_s), u)
        return self._feed(float(t_s))

    def update_encoder_angles(self, t_s: float, encoder_angles_rad: ArrayLike) -> bool:
        """External encoder angles (4,) [rad] stamped ``t_s`` [s]."""
        a = self._finite4(encoder_angles_rad, 'encoder_angles_rad')
        if a is None or not math.isfinite(float(t_s)):
            self.rejected += 1
            return False
        if self.compiled:
            kernels.cable_bending_vector(
                a,
                self.encoder_offsets_rad,
                self.encoder_scale,
                self._cable_pinv,
                self.rig.pulley_radius_m,
                self._u_encoder,
            )
            if not kernels.all_finite(self._u_encoder):
                self._t_encoder_s = math.nan
                self.rejected += 1
                return False
            if self.calibration is not None:
                self.calibration.observe_encoder(float(t_s), self._u_encoder)
            self._t_encoder_s = float(t_s)
            return self._feed_compiled(float(t_s))
        with np.errstate(over='ignore', invalid='ignore'):  # huge angles: rejected below
            q = (a - self.encoder_offsets_rad) * self.encoder_scale
        u = self._cable_sample(q)
        if u is None:
            self._encoder = None
            self.rejected += 1
            return False
        if self.calibration is not None:
            self.calibration.observe_encoder(float(t_s), u)
        self._encoder = (float(t_s), u)
        return self._feed(float(t_s))

    def observe_servo_angles(self, t_s: float, servo_angles_rad: ArrayLike) -> None:
        """A servo sample that is not fed (standby): only the calibration sees it."""
        if self.calibration is None:
            return
        q = self._finite4(servo_angles_rad, 'servo_angles_rad')
        if q is None or not math.isfinite(float(t_s)):
            return
        u = self._cable_sample(q)
        if u is not None:
            self.calibration.observe_servo(float(t_s), u)

    def observe_encoder_angles(self, t_s: float, encoder_angles_rad: ArrayLike) -> None:
        """An encoder sample that is not fed (standby): only the calibration sees it."""
        if self.calibration is None:
            return
        a = self._finite4(encoder_angles_rad, 'encoder_angles_rad')
        if a is None or not math.isfinite(float(t_s)):
            return
        with np.errstate(over='ignore', invalid='ignore'):
            q = (a - self.encoder_offsets_rad) * self.encoder_scale
        u = self._cable_sample(q)
        if u is not None:
            self.calibration.observe_encoder(float(t_s), u)

    def update_imu_orientation(self, t_s: float, orientation: ArrayLike) -> bool:
        """IMU attitude, world <- IMU, as a quaternion ``(x, y, z, w)`` or a (3, 3) matrix.

        Only stored; it corrects the next cable sample(s) while fresh. Returns ``False`` (counted)
        for non-finite or degenerate input.
        """
        arr = np.asarray(orientation, dtype=np.float64)
        if arr.shape not in ((4,), (3, 3)):
            raise ValueError(f'orientation must be (4,) or (3, 3), got {arr.shape}')
        if not math.isfinite(float(t_s)) or not np.all(np.isfinite(arr)):
            self.rejected += 1
            return False
        if arr.shape == (4,):
            if float(np.linalg.norm(arr)) < 1e-9:
                self.rejected += 1
                return False
            r_wi = rotation_from_quaternion_xyzw(arr)
        else:
            r_wi = arr
        r_wt = r_wi @ self.tip_from_imu.T
        self._imu = (float(t_s), bending_vector_from_tip_rotation(r_wt))
        return True

    def predict(self, t_s: float) -> None:
        """Move the query time to ``t_s``: ``state`` becomes ``u + (t_s - t_last) du``.

        The observer itself is not advanced (its next step spans the whole interval since the
        last sample, so the result does not depend on how often ``predict`` is called). Times
        before the last sample evaluate at the last sample; the extrapolation stops after
        ``max_coast_s`` without samples (the state then holds).
        """
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f't_s must be finite, got {t_s!r}')
        self._t_query_s = max(t, self._t_s)

    # ------------------------------------------------------------------ outputs
    @property
    def state(self) -> tuple[FloatArray, FloatArray]:
        """``(u, du)`` (2,) [rad], [rad/s] at the latest sample/prediction time."""
        if not self._started:
            return np.zeros(2), np.zeros(2)
        dt = min(self._t_query_s - self._t_s, self.max_coast_s)
        return self._diff.z0 + dt * self._diff.z1, self._diff.z1.copy()

    def state_into(self, u_out: FloatArray, du_out: FloatArray) -> None:
        """Write ``state`` into the caller's (2,) arrays (no allocation; the node's 100 Hz path)."""
        if not self._started:
            u_out[:] = 0.0
            du_out[:] = 0.0
            return
        dt = min(self._t_query_s - self._t_s, self.max_coast_s)
        if self.compiled:
            kernels.extrapolate_into(self._diff.z0, self._diff.z1, dt, u_out, du_out)
            return
        np.multiply(self._diff.z1, dt, out=u_out)
        u_out += self._diff.z0
        du_out[:] = self._diff.z1

    @property
    def t_s(self) -> float:
        """Time [s] of ``state`` (``-inf`` before the first sample)."""
        return self._t_query_s

    @property
    def sample_t_s(self) -> float:
        """Stamp [s] of the last sample fed to the observer (``-inf`` before the first)."""
        return self._t_s

    # ------------------------------------------------------------------ internals
    def _finite4(self, value: ArrayLike, name: str) -> FloatArray | None:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (4,):
            raise ValueError(f'{name} must have shape (4,), got {arr.shape}')
        if self.compiled:
            return arr if kernels.all_finite(arr) else None
        return arr if np.all(np.isfinite(arr)) else None

    def _calibrate_servo(self, t: float, raw: FloatArray, out: FloatArray) -> None:
        """``out`` = the calibrated servo bending of the finite ``raw`` (the fit sees raw)."""
        if self.calibration is None:
            if out is not raw:
                out[:] = raw
            return
        self.calibration.observe_servo(t, raw)
        self.calibration.correct_into(raw, out)

    def _cable_sample(self, q: FloatArray) -> FloatArray | None:
        """Bending vector of equivalent servo angles ``q`` (eq. (3)); ``None`` if not finite
        (angles so large that the map overflows; such a sample is dropped, not kept)."""
        if not np.all(np.isfinite(q)):
            return None
        with np.errstate(over='ignore', invalid='ignore'):
            u = cables.bending_vector_from_servo_angles(q, self.rig)
        return u if np.all(np.isfinite(u)) else None

    def _feed_compiled(self, t: float) -> bool:
        """``_feed`` by :func:`kernels.arm_step` (same freshness rules, state in place)."""
        if self._started and t <= self._t_s:
            self.rejected += 1
            return False
        age = self.max_source_age_s
        imu_weight = 0.0
        u_imu = self._no_imu
        if self.imu_weight > 0.0 and self._imu is not None and abs(t - self._imu[0]) <= age:
            imu_weight, u_imu = self.imu_weight, self._imu[1]
        code = kernels.arm_step(
            self._u_servo,
            abs(t - self._t_servo_s) <= age,
            self._u_encoder,
            abs(t - self._t_encoder_s) <= age,
            self.encoder_weight,
            u_imu,
            imu_weight,
            self._started,
            t - self._t_s if self._started else 1.0,
            self._diff.lambda1,
            self._diff.lambda2,
            self._diff.z0,
            self._diff.z1,
        )
        if code != kernels.ARM_FED:
            self.rejected += 1
            return False
        self._started = True
        self._t_s = t
        self._t_query_s = max(self._t_query_s, t)
        self.accepted += 1
        return True

    def _fresh(self, sample: tuple[float, FloatArray] | None, t: float) -> FloatArray | None:
        if sample is None or abs(t - sample[0]) > self.max_source_age_s:
            return None
        return sample[1]

    def _measurement(self, t: float) -> FloatArray:
        us = self._fresh(self._servo, t)
        ue = self._fresh(self._encoder, t)
        if us is not None and ue is not None:
            u = (1.0 - self.encoder_weight) * us + self.encoder_weight * ue
        else:
            u = us if us is not None else ue  # type: ignore[assignment]
        ui = self._fresh(self._imu, t)
        if ui is not None and self.imu_weight > 0.0:
            u = (1.0 - self.imu_weight) * u + self.imu_weight * ui
        return u

    def _feed(self, t: float) -> bool:
        if self._started and t <= self._t_s:
            self.rejected += 1
            return False
        u = self._measurement(t)
        if not np.all(np.isfinite(u)):
            self.rejected += 1
            return False
        if not self._started:
            self._diff.reset(u)
            self._started = True
        else:
            z0, z1 = self._diff.z0.copy(), self._diff.z1.copy()
            with np.errstate(over='ignore', invalid='ignore'):  # checked just below
                self._diff.step(u, t - self._t_s)
            if not (np.all(np.isfinite(self._diff.z0)) and np.all(np.isfinite(self._diff.z1))):
                self._diff.z0, self._diff.z1 = z0, z1
                self.rejected += 1
                return False
        self._t_s = t
        self._t_query_s = max(self._t_query_s, t)
        self.accepted += 1
        return True


def arm_tuning(p: Mapping[str, Any]) -> dict[str, Any]:
    """Keyword arguments of :class:`ArmStateEstimator` from observer parameters ``p``
    (config/observer.yaml's ``arm.*`` names, flattened). The observer node and the ROS-free
    pipeline both build from it."""
    weight = {'encoders': 1.0, 'servo': 0.0, 'blend': p['arm.encoder_weight']}[p['arm.source']]
    r_enc = float(p['arm.encoder_pulley_radius_m'])
    return {
        'lipschitz_bound_rad_s2': p['arm.lipschitz_bound_rad_s2'],
        'imu_weight': p['arm.imu_weight'],
        'encoder_weight': weight,
        'encoder_pulley_radius_m': r_enc if r_enc > 0.0 else None,
        'encoder_offsets_rad': list(p['arm.encoder_offsets_rad']),
        'max_source_age_s': p['arm.max_source_age_s'],
        'max_coast_s': p['arm.max_coast_s'],
    }
