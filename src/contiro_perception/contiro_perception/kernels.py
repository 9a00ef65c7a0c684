"""Compiled (numba) steps of the observers: the per-sample work of the observer node's hot path.

Each kernel is the same arithmetic as the readable numpy code it replaces, written on plain
floats and explicit loops so that it compiles without temporaries; the numpy code stays the
oracle (``compiled=False`` on the estimators runs it) and ``test/contiro_perception/
test_kernels.py`` checks kernel against oracle over multi-step sequences.

* :func:`sto_step` / :func:`sto_step_into` -- one implicit-Euler step of Levant's first-order
  differentiator (super_twisting.py, closed form of Mojallizadeh, Brogliato & Acary 2021);
* :func:`cable_bending_vector` -- encoder or servo angles to the bending vector through the
  least-squares inverse of the cable map, paper eq. (3) (arm_state.py);
* :func:`arm_step` -- the arm state estimator's blend of its sources and its STO step (paper
  Sec. 2.4, arm_state.py);
* :func:`cv_extrapolate` -- state and covariance over ``dt`` with paper eq. (9), ``xi`` white
  (obstacle_estimator.py);
* :func:`kalman_update`, :func:`sto_obstacle_update`, :func:`fd_obstacle_update` -- the prior,
  Mahalanobis gate and correction of the three obstacle estimators (kalman.py,
  super_twisting.py, finite_difference.py, with the residual covariance of
  obstacle_estimator.py);
* :func:`tip_pose`, :func:`tip_rotation_into` -- tip position (paper eq. (1)) and tip
  orientation (quaternion, rotation matrix);
* :func:`sonar_measurement`, :func:`association_d2` -- obstacle centre and covariance from a
  range reading and its Mahalanobis distance to a track (obstacle_measurement.py).

The estimator kernels never leave a half-written state: they compute into caller-owned scratch
arrays, check that everything is finite and only then copy into the state arrays. Return codes
of the obstacle updates: :data:`ACCEPTED`, :data:`REJECTED_GATE`, :data:`REJECTED_NONFINITE`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from contiro_model import kernels as model_kernels
from contiro_model.jit import kernel

FloatArray = NDArray[np.float64]

__all__ = [
    'ACCEPTED',
    'ARM_FED',
    'ARM_NONFINITE_MEASUREMENT',
    'ARM_NONFINITE_RESULT',
    'REJECTED_GATE',
    'REJECTED_NONFINITE',
    'all_finite',
    'all_positive_finite',
    'arm_step',
    'association_d2',
    'cable_bending_vector',
    'cv_extrapolate',
    'extrapolate_into',
    'fd_obstacle_update',
    'fill_odometry_covariances',
    'kalman_update',
    'project_onto_line_into',
    'sonar_measurement',
    'sto_obstacle_update',
    'sto_step',
    'sto_step_into',
    'tip_pose',
    'tip_rotation_into',
]

ACCEPTED = 0
REJECTED_GATE = 1
REJECTED_NONFINITE = 2

ARM_FED = 0
ARM_NONFINITE_MEASUREMENT = 1
ARM_NONFINITE_RESULT = 2

_SMALL_ANGLE_RAD = 1e-4  # below it sin(theta/2)/theta by its series (error < theta^4/3840)


# ---------------------------------------------------------------------- super-twisting
@kernel
def _positive_root(a: float, c: float) -> float:
    """Non-negative root of ``s^2 + a s - c = 0`` (``a, c >= 0``), without cancellation."""
    den = a + math.sqrt(a * a + 4.0 * c)
    if den > 0.0:
        return 2.0 * c / den
    return 0.0


@kernel
def sto_step(
    z0: float, z1: float, f: float, h: float, lambda1: float, lambda2: float
) -> tuple[float, float]:
    """One implicit-Euler super-twisting step (super_twisting.py, ``sto_step_implicit``).

    ``a = h lambda1``, ``b = f - z0 - h z1``: ``|b| <= h^2 lambda2`` slides (``z0+ = f``,
    ``z1+ = z1 + b / h``), otherwise ``z0+ = f -+ s^2`` with ``s`` the root of
    ``s^2 + a s - (|b| - h^2 lambda2) = 0`` and ``z1+ = z1 +- h lambda2`` (Levant's
    differentiator, implicit discretisation of Mojallizadeh, Brogliato & Acary, IJRNC 2021).
    ``h > 0`` is the caller's to check.
    """
    a = h * lambda1
    b = f - z0 - h * z1
    thr = h * h * lambda2
    if b > thr:
        s = _positive_root(a, b - thr)
        return f - s * s, z1 + h * lambda2
    if b < -thr:
        s = _positive_root(a, -b - thr)
        return f + s * s, z1 - h * lambda2
    return f, z1 + b / h


@kernel
def sto_step_into(
    z0: FloatArray,
    z1: FloatArray,
    f: FloatArray,
    h: float,
    lambda1: FloatArray,
    lambda2: FloatArray,
    z0_out: FloatArray,
    z1_out: FloatArray,
) -> None:
    """:func:`sto_step` elementwise over 1-D arrays (outputs may alias the inputs)."""
    for i in range(z0.size):
        a, b = sto_step(z0[i], z1[i], f[i], h, lambda1[i], lambda2[i])
        z0_out[i] = a
        z1_out[i] = b


@kernel
def all_finite(values: FloatArray) -> bool:
    """``True`` when every element of the 1-D array is finite."""
    for i in range(values.size):  # noqa: SIM110 (a plain loop: numba compiles it, exits early)
        if not math.isfinite(values[i]):
            return False
    return True


@kernel
def all_positive_finite(values: FloatArray) -> bool:
    """``True`` when every element of the 1-D array is finite and > 0 (a variance)."""
    for i in range(values.size):  # noqa: SIM110 (a plain loop: numba compiles it, exits early)
        if not (math.isfinite(values[i]) and values[i] > 0.0):
            return False
    return True


# ---------------------------------------------------------------------- arm state
@kernel
def cable_bending_vector(
    angles_rad: FloatArray,
    offsets_rad: FloatArray,
    scale: float,
    cable_pinv: FloatArray,
    pulley_radius_m: float,
    out: FloatArray,
) -> None:
    """Bending vector ``out`` (2,) from four spool angles [rad] (paper eq. (3), least squares).

    ``q = (angles - offsets) scale`` is the equivalent servo angle, ``dl = -q r_p`` the cable
    length change and ``u = A^+ dl`` with ``cable_pinv`` = ``A^+`` (2, 4) of the cable matrix
    (``contiro_model.cables.bending_vector_from_servo_angles``). Servo angles: offsets 0,
    scale 1.
    """
    for i in range(2):
        acc = 0.0
        for j in range(4):
            acc += -((angles_rad[j] - offsets_rad[j]) * scale) * pulley_radius_m * cable_pinv[i, j]
        out[i] = acc


@kernel
def arm_step(
    u_servo: FloatArray,
    use_servo: bool,
    u_encoder: FloatArray,
    use_encoder: bool,
    encoder_weight: float,
    u_imu: FloatArray,
    imu_weight: float,
    started: bool,
    h: float,
    lambda1: FloatArray,
    lambda2: FloatArray,
    z0: FloatArray,
    z1: FloatArray,
) -> int:
    """Blend the fresh sources into one bending-vector sample and take one STO step in place.

    Measurement (arm_state.py, paper Sec. 2.4): both cable sources fresh ->
    ``(1 - w_e) u_servo + w_e u_encoder``, else the fresh one; then, with ``imu_weight`` > 0
    (0 when the IMU sample is stale), ``(1 - w_i) u + w_i u_imu``. Not ``started``: the
    differentiator starts at ``z0 = u``, ``z1 = 0``; otherwise :func:`sto_step` over ``h`` > 0.
    Returns :data:`ARM_FED`, or :data:`ARM_NONFINITE_MEASUREMENT` /
    :data:`ARM_NONFINITE_RESULT` with ``z0``, ``z1`` untouched.
    """
    u0 = 0.0
    u1 = 0.0
    if use_servo and use_encoder:
        u0 = (1.0 - encoder_weight) * u_servo[0] + encoder_weight * u_encoder[0]
        u1 = (1.0 - encoder_weight) * u_servo[1] + encoder_weight * u_encoder[1]
    elif use_servo:
        u0 = u_servo[0]
        u1 = u_servo[1]
    else:
        u0 = u_encoder[0]
        u1 = u_encoder[1]
    if imu_weight > 0.0:
        u0 = (1.0 - imu_weight) * u0 + imu_weight * u_imu[0]
        u1 = (1.0 - imu_weight) * u1 + imu_weight * u_imu[1]
    if not (math.isfinite(u0) and math.isfinite(u1)):
        return ARM_NONFINITE_MEASUREMENT
    if not started:
        z0[0] = u0
        z0[1] = u1
        z1[0] = 0.0
        z1[1] = 0.0
        return ARM_FED
    a0, b0 = sto_step(z0[0], z1[0], u0, h, lambda1[0], lambda2[0])
    a1, b1 = sto_step(z0[1], z1[1], u1, h, lambda1[1], lambda2[1])
    if not (math.isfinite(a0) and math.isfinite(b0) and math.isfinite(a1) and math.isfinite(b1)):
        return ARM_NONFINITE_RESULT
    z0[0] = a0
    z0[1] = a1
    z1[0] = b0
    z1[1] = b1
    return ARM_FED


@kernel
def extrapolate_into(
    z0: FloatArray, z1: FloatArray, dt_s: float, z0_out: FloatArray, z1_out: FloatArray
) -> None:
    """``z0_out = z0 + dt z1``, ``z1_out = z1`` (the arm state at the query time: eq. (9)
    with ``xi = 0`` in bending-vector coordinates)."""
    for i in range(z0.size):
        z0_out[i] = z0[i] + dt_s * z1[i]
        z1_out[i] = z1[i]


@kernel
def tip_pose(u0: float, u1: float, length_m: float) -> tuple[float, ...]:
    """Tip ``(x, y, z, qx, qy, qz, qw)``: position of paper eq. (1) and the tip orientation.

    The tip frame is the base frame turned by ``theta = |u|`` about ``k = (-u1, u0, 0) /
    theta`` (``kinematics.tip_rotation``), so its quaternion is ``(k sin(theta/2),
    cos(theta/2))``, ``w >= 0`` as ``conversions.rotation_to_quaternion`` gives it.
    """
    x, y, z = model_kernels.tip_position(u0, u1, length_m)
    theta = math.sqrt(u0 * u0 + u1 * u1)
    if theta < _SMALL_ANGLE_RAD:
        t2 = theta * theta
        half_sinc = 0.5 - t2 / 48.0 + t2 * t2 / 3840.0
    else:
        half_sinc = math.sin(0.5 * theta) / theta
    qw = math.cos(0.5 * theta)
    qx = -u1 * half_sinc
    qy = u0 * half_sinc
    if qw < 0.0:
        qx, qy, qw = -qx, -qy, -qw
    return x, y, z, qx, qy, 0.0, qw


@kernel
def tip_rotation_into(u0: float, u1: float, out: FloatArray) -> None:
    """Tip rotation (3, 3) ``R = I + S K + C K^2``, ``K = [(-u1, u0, 0)]x`` (paper eq. (1);
    ``kinematics.tip_rotation``, with ``C``, ``S`` the shape functions at ``theta^2``)."""
    c, _, _, s, _, _ = model_kernels.shape_functions_at(u0 * u0 + u1 * u1)
    out[0, 0] = 1.0 - c * u0 * u0
    out[0, 1] = -c * u0 * u1
    out[0, 2] = s * u0
    out[1, 0] = -c * u0 * u1
    out[1, 1] = 1.0 - c * u1 * u1
    out[1, 2] = s * u1
    out[2, 0] = -s * u0
    out[2, 1] = -s * u1
    out[2, 2] = 1.0 - c * (u0 * u0 + u1 * u1)


# ---------------------------------------------------------------------- obstacle estimators
@kernel
def cv_extrapolate(
    x: FloatArray, cov: FloatArray, dt_s: float, q: float, x_out: FloatArray, cov_out: FloatArray
) -> None:
    """``x_out = F x``, ``cov_out = sym(F P F^T + Q)`` over ``dt_s`` (paper eq. (9), xi = 0).

    ``F = [[I, dt I], [0, I]]`` and the white-acceleration noise ``Q = q [[dt^3/3 I,
    dt^2/2 I], [dt^2/2 I, dt I]]`` (obstacle_estimator.py, ``constant_velocity_covariance``).
    Outputs must not alias the inputs.
    """
    for i in range(3):
        x_out[i] = x[i] + dt_s * x[i + 3]
        x_out[i + 3] = x[i + 3]
    # F P row by row (rows 3-5 unchanged), then (F P) F^T column by column, into cov_out.
    for i in range(6):
        for j in range(6):
            cov_out[i, j] = cov[i, j] + dt_s * cov[i + 3, j] if i < 3 else cov[i, j]
    for i in range(6):
        for j in range(3):
            cov_out[i, j] = cov_out[i, j] + dt_s * cov_out[i, j + 3]
    q_pp = q * dt_s**3 / 3.0
    q_pv = q * dt_s**2 / 2.0
    q_vv = q * dt_s
    for i in range(3):
        cov_out[i, i] += q_pp
        cov_out[i, i + 3] += q_pv
        cov_out[i + 3, i] += q_pv
        cov_out[i + 3, i + 3] += q_vv
    for i in range(6):
        for j in range(i + 1, 6):
            s = 0.5 * (cov_out[i, j] + cov_out[j, i])
            cov_out[i, j] = s
            cov_out[j, i] = s


@kernel
def _solve3(a: FloatArray, ncols: int) -> bool:
    """Solve ``S Y = B`` in place for ``a = [S | B]`` (3, 3 + ncols): Gaussian elimination with
    partial pivoting (as LAPACK's gesv). ``False`` when a pivot is exactly zero (singular)."""
    n = 3 + ncols
    for k in range(3):
        p = k
        for i in range(k + 1, 3):
            if abs(a[i, k]) > abs(a[p, k]):
                p = i
        if a[p, k] == 0.0:
            return False
        if p != k:
            for j in range(n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
        for i in range(k + 1, 3):
            m = a[i, k] / a[k, k]
            for j in range(k, n):
                a[i, j] -= m * a[k, j]
    for j in range(3, n):
        for i in range(2, -1, -1):
            acc = a[i, j]
            for k in range(i + 1, 3):
                acc -= a[i, k] * a[k, j]
            a[i, j] = acc / a[i, i]
    return True


@kernel
def _gate(
    z: FloatArray,
    r: FloatArray,
    x_prior: FloatArray,
    cov_prior: FloatArray,
    work: FloatArray,
    with_gain: bool,
) -> float:
    """Squared Mahalanobis distance of ``z - w_prior`` with ``S = P_pp + diag(r)``.

    ``work`` (3, 10): on return column 3 holds ``S^-1 nu`` and, ``with_gain``, columns 4-9
    ``S^-1 P_prior[0:3, :]`` (the transposed Kalman gain). ``inf`` when ``S`` is singular.
    """
    for i in range(3):
        for j in range(3):
            work[i, j] = cov_prior[i, j]
        work[i, i] += r[i]
        work[i, 3] = z[i] - x_prior[i]
        if with_gain:
            for j in range(6):
                work[i, 4 + j] = cov_prior[i, j]
    if not _solve3(work, 7 if with_gain else 1):
        return math.inf
    d2 = 0.0
    for i in range(3):
        d2 += (z[i] - x_prior[i]) * work[i, 3]
    return d2


@kernel
def _finite_state(x: FloatArray, cov: FloatArray) -> bool:
    for i in range(6):
        if not math.isfinite(x[i]):
            return False
        for j in range(6):
            if not math.isfinite(cov[i, j]):
                return False
    return True


@kernel
def _commit(x_new: FloatArray, cov_new: FloatArray, x: FloatArray, cov: FloatArray) -> None:
    for i in range(6):
        x[i] = x_new[i]
        for j in range(6):
            cov[i, j] = cov_new[i, j]


@kernel
def kalman_update(
    x: FloatArray,
    cov: FloatArray,
    z: FloatArray,
    r: FloatArray,
    dt_prior_s: float,
    q: float,
    gate_chi2: float,
    scratch_x: FloatArray,
    scratch_cov: FloatArray,
    work: FloatArray,
) -> tuple[int, float]:
    """Prior, gate and Joseph-form update of the constant-velocity Kalman filter (kalman.py).

    Prior over ``dt_prior_s`` by :func:`cv_extrapolate` (paper eq. (9)); gate on
    ``nu^T S^-1 nu > gate_chi2`` (or non-finite); ``K = P H^T S^-1``, ``x = x_p + K nu``,
    ``P = (I - K H) P_p (I - K H)^T + K R K^T`` symmetrised. ``x`` (6,), ``cov`` (6, 6) are
    updated in place on :data:`ACCEPTED` only. Scratch: ``scratch_x`` (2, 6),
    ``scratch_cov`` (2, 6, 6), ``work`` (3, 10). Returns ``(code, d2)``.
    """
    xp = scratch_x[0]
    pp = scratch_cov[0]
    cv_extrapolate(x, cov, dt_prior_s, q, xp, pp)
    d2 = _gate(z, r, xp, pp, work, True)
    if not math.isfinite(d2) or d2 > gate_chi2:
        return REJECTED_GATE, d2
    xn = scratch_x[1]
    pn = scratch_cov[1]
    # k[i, m] = work[m, 4 + i]; a = I - K H differs from I in its first three columns.
    for i in range(6):
        acc = 0.0
        for m in range(3):
            acc += work[m, 4 + i] * (z[m] - xp[m])
        xn[i] = xp[i] + acc
    for i in range(6):
        for j in range(6):
            # (A P_p A^T)_ij + (K R K^T)_ij with A_ik = delta_ik - K_ik [k < 3].
            acc = 0.0
            for k in range(6):
                a_ik = (1.0 if i == k else 0.0) - (work[k, 4 + i] if k < 3 else 0.0)
                if a_ik == 0.0:
                    continue
                inner = 0.0
                for m in range(6):
                    a_jm = (1.0 if j == m else 0.0) - (work[m, 4 + j] if m < 3 else 0.0)
                    inner += pp[k, m] * a_jm
                acc += a_ik * inner
            for m in range(3):
                acc += work[m, 4 + i] * r[m] * work[m, 4 + j]
            pn[i, j] = acc
    for i in range(6):
        for j in range(i + 1, 6):
            s = 0.5 * (pn[i, j] + pn[j, i])
            pn[i, j] = s
            pn[j, i] = s
    if not _finite_state(xn, pn):
        return REJECTED_NONFINITE, d2
    _commit(xn, pn, x, cov)
    return ACCEPTED, d2


@kernel
def _nan_max(a: float, b: float) -> float:
    """``np.maximum``: NaN if either is NaN."""
    if math.isnan(a) or math.isnan(b):
        return math.nan
    return a if a > b else b


@kernel
def _residual_update(
    dt_s: float,
    z: FloatArray,
    x_prior: FloatArray,
    velocity: FloatArray,
    r: FloatArray,
    residuals: FloatArray,
    tau_s: float,
    velocity_std_floor_m_s: float,
    res_new: FloatArray,
    cov_new: FloatArray,
) -> None:
    """``ResidualCovariance.update`` then ``.covariance()`` (obstacle_estimator.py), into
    ``res_new`` (4, 3) (rows: nu2, v_mean, v_var, r; ``residuals`` is the current one) and the
    diagonal ``cov_new``."""
    w = 1.0 - math.exp(-dt_s / tau_s)
    floor2 = velocity_std_floor_m_s**2
    for i in range(6):
        for j in range(6):
            cov_new[i, j] = 0.0
    for i in range(3):
        nu = z[i] - x_prior[i]
        nu2 = (1.0 - w) * residuals[0, i] + w * nu**2
        dv = velocity[i] - residuals[1, i]
        res_new[0, i] = nu2
        res_new[1, i] = residuals[1, i] + w * dv
        v_var = (1.0 - w) * (residuals[2, i] + w * dv**2)
        res_new[2, i] = v_var
        res_new[3, i] = r[i]
        cov_new[i, i] = _nan_max(nu2 - r[i], r[i])
        cov_new[i + 3, i + 3] = _nan_max(v_var, floor2)


@kernel
def _commit_residuals(res_new: FloatArray, residuals: FloatArray) -> None:
    for k in range(4):
        for i in range(3):
            residuals[k, i] = res_new[k, i]


@kernel
def sto_obstacle_update(
    x: FloatArray,
    cov: FloatArray,
    z: FloatArray,
    r: FloatArray,
    dt_s: float,
    dt_prior_s: float,
    q: float,
    gate_chi2: float,
    lambda1: FloatArray,
    lambda2: FloatArray,
    residuals: FloatArray,
    tau_s: float,
    velocity_std_floor_m_s: float,
    scratch_x: FloatArray,
    scratch_cov: FloatArray,
    work: FloatArray,
    res_new: FloatArray,
) -> tuple[int, float]:
    """Gate, then one super-twisting step per axis from the anchor over ``dt_s`` (paper Sec.
    2.4, eq. (9); super_twisting.py) with the residual covariance.

    Prior and gate as :func:`kalman_update` (``dt_prior_s`` = ``dt_s`` capped at the coasting
    limit); ``residuals`` (4, 3) = ``[nu2, v_mean, v_var, r]`` updated in place with ``x``,
    ``cov`` on :data:`ACCEPTED` only. Returns ``(code, d2)``.
    """
    xp = scratch_x[0]
    pp = scratch_cov[0]
    cv_extrapolate(x, cov, dt_prior_s, q, xp, pp)
    d2 = _gate(z, r, xp, pp, work, False)
    if not math.isfinite(d2) or d2 > gate_chi2:
        return REJECTED_GATE, d2
    xn = scratch_x[1]
    pn = scratch_cov[1]
    for i in range(3):
        a, b = sto_step(x[i], x[i + 3], z[i], dt_s, lambda1[i], lambda2[i])
        xn[i] = a
        xn[i + 3] = b
    _residual_update(dt_s, z, xp, xn[3:6], r, residuals, tau_s, velocity_std_floor_m_s, res_new, pn)
    if not _finite_state(xn, pn):
        return REJECTED_NONFINITE, d2
    _commit(xn, pn, x, cov)
    _commit_residuals(res_new, residuals)
    return ACCEPTED, d2


@kernel
def fd_obstacle_update(
    x: FloatArray,
    cov: FloatArray,
    z: FloatArray,
    r: FloatArray,
    dt_s: float,
    dt_prior_s: float,
    q: float,
    gate_chi2: float,
    cutoff_hz: float,
    residuals: FloatArray,
    tau_s: float,
    velocity_std_floor_m_s: float,
    scratch_x: FloatArray,
    scratch_cov: FloatArray,
    work: FloatArray,
    res_new: FloatArray,
) -> tuple[int, float]:
    """Gate, then the low-pass filtered finite difference (finite_difference.py):
    ``v = v + a ((z - w) / dt - v)``, ``a = 1 - exp(-2 pi f_c dt)``, ``w = z``, with the
    residual covariance. Arguments and result as :func:`sto_obstacle_update`."""
    xp = scratch_x[0]
    pp = scratch_cov[0]
    cv_extrapolate(x, cov, dt_prior_s, q, xp, pp)
    d2 = _gate(z, r, xp, pp, work, False)
    if not math.isfinite(d2) or d2 > gate_chi2:
        return REJECTED_GATE, d2
    xn = scratch_x[1]
    pn = scratch_cov[1]
    a = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)
    for i in range(3):
        v_raw = (z[i] - x[i]) / dt_s
        xn[i] = z[i]
        xn[i + 3] = x[i + 3] + a * (v_raw - x[i + 3])
    _residual_update(dt_s, z, xp, xn[3:6], r, residuals, tau_s, velocity_std_floor_m_s, res_new, pn)
    if not _finite_state(xn, pn):
        return REJECTED_NONFINITE, d2
    _commit(xn, pn, x, cov)
    _commit_residuals(res_new, residuals)
    return ACCEPTED, d2


# ---------------------------------------------------------------------- sonar measurement
@kernel
def sonar_measurement(
    range_m: float,
    tip_position_m: FloatArray,
    tip_rotation: FloatArray,
    mount_offset_m: FloatArray,
    mount_axis: FloatArray,
    obstacle_radius_m: float,
    accuracy_m: float,
    field_of_view_rad: float,
    has_rail: bool,
    rail_point_m: FloatArray,
    rail_direction: FloatArray,
    rail_floor_variance_m2: float,
    centre_out: FloatArray,
    cov_out: FloatArray,
) -> None:
    """Obstacle centre (3,) and covariance (3, 3) from one valid range reading
    (``obstacle_measurement.obstacle_measurement_from_range``; the caller checks the reading).

    Beam ``d = unit(R unit(axis))`` from ``o = p + R offset``; centre ``o + (r + rho) d``;
    covariance ``sigma_a^2 d d^T + sigma_l^2 (I - d d^T)``, ``sigma_a^2 = a^2 / 3``,
    ``sigma_l^2 = ((r + rho) tan(fov / 2))^2 / 4``; with a rail, both projected on it:
    ``p0 + ((c - p0) . e) e`` and ``(e^T C e) e e^T + floor I``.
    """
    n_ax = math.sqrt(mount_axis[0] ** 2 + mount_axis[1] ** 2 + mount_axis[2] ** 2)
    d0 = 0.0
    d1 = 0.0
    d2 = 0.0
    for j in range(3):
        a = mount_axis[j] / n_ax
        d0 += tip_rotation[0, j] * a
        d1 += tip_rotation[1, j] * a
        d2 += tip_rotation[2, j] * a
    n_d = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    d = (d0 / n_d, d1 / n_d, d2 / n_d)
    reach = range_m + obstacle_radius_m
    for i in range(3):
        o = tip_position_m[i]
        for j in range(3):
            o += tip_rotation[i, j] * mount_offset_m[j]
        centre_out[i] = o + reach * d[i]
    var_a = accuracy_m**2 / 3.0
    radius_b = reach * math.tan(0.5 * field_of_view_rad)
    var_l = radius_b**2 / 4.0
    for i in range(3):
        for j in range(3):
            dd = d[i] * d[j]
            cov_out[i, j] = var_a * dd + var_l * ((1.0 if i == j else 0.0) - dd)
    if not has_rail:
        return
    n_e = math.sqrt(rail_direction[0] ** 2 + rail_direction[1] ** 2 + rail_direction[2] ** 2)
    e = (rail_direction[0] / n_e, rail_direction[1] / n_e, rail_direction[2] / n_e)
    s = 0.0
    for i in range(3):
        s += (centre_out[i] - rail_point_m[i]) * e[i]
    for i in range(3):
        centre_out[i] = rail_point_m[i] + s * e[i]
    ece = 0.0
    for i in range(3):
        for j in range(3):
            ece += e[i] * cov_out[i, j] * e[j]
    for i in range(3):
        for j in range(3):
            cov_out[i, j] = ece * e[i] * e[j] + (rail_floor_variance_m2 if i == j else 0.0)


@kernel
def association_d2(
    centre: FloatArray,
    cov: FloatArray,
    position: FloatArray,
    position_cov: FloatArray,
    work: FloatArray,
) -> float:
    """``nu^T (P + C)^-1 nu`` with ``nu = centre - position`` (the sonar's association to a
    track, observer_node.py); ``inf`` when the sum is singular. ``work``: (3, 10) scratch."""
    for i in range(3):
        for j in range(3):
            work[i, j] = position_cov[i, j] + cov[i, j]
        work[i, 3] = centre[i] - position[i]
    if not _solve3(work, 1):
        return math.inf
    out = 0.0
    for i in range(3):
        out += (centre[i] - position[i]) * work[i, 3]
    return out


@kernel
def project_onto_line_into(
    point_m: FloatArray, line_point_m: FloatArray, line_direction: FloatArray, out: FloatArray
) -> None:
    """``p0 + ((p - p0) . e) e`` with ``e`` the unit ``line_direction``
    (``obstacle_measurement.project_onto_line``; ``out`` may alias ``point_m``)."""
    n_e = math.sqrt(line_direction[0] ** 2 + line_direction[1] ** 2 + line_direction[2] ** 2)
    s = 0.0
    for i in range(3):
        s += (point_m[i] - line_point_m[i]) * (line_direction[i] / n_e)
    for i in range(3):
        out[i] = line_point_m[i] + s * (line_direction[i] / n_e)


@kernel
def fill_odometry_covariances(cov: FloatArray, pose_cov: FloatArray, twist_cov: FloatArray) -> None:
    """The symmetrised position and velocity blocks of ``cov`` (6, 6) into the linear blocks of
    nav_msgs/Odometry's row-major (36,) pose and twist covariances (the rest is left as is)."""
    for i in range(3):
        for j in range(3):
            pose_cov[6 * i + j] = 0.5 * (cov[i, j] + cov[j, i])
            twist_cov[6 * i + j] = 0.5 * (cov[3 + i, 3 + j] + cov[3 + j, 3 + i])
