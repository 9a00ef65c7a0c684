"""Nominal Lagrangian dynamics of the constant-curvature arm (paper eq. (4)-(8)).

Generalized coordinates are the bending vector ``u`` (see ``kinematics``). The arm's inertia is
lumped into point masses on the backbone: disk ``k = 1..n`` sits at arc length
``s_k = k L / n`` and carries its own mass plus ``1/n`` of the backbone mass; the payload is a
point mass at the tip (merged with the last disk, which is at the tip). With ``J_k = dp_k/du``
(``p_k`` from paper eq. (1)) the terms of paper eq. (4)
``Q(u) ddu + F(u, du) du + E(u) + psi_f = psi`` are

    Q(u)     = sum_k m_k J_k^T J_k                        (mass matrix, symmetric p.d.)
    F(u, du) = sum_k m_k J_k^T Jdot_k,  Jdot_k = d2p_k/du2 . du   (Qdot - 2F is skew)
    E(u)     = dV/du = -sum_k m_k J_k^T g                  (gravity, g = rig.gravity_m_s2)
    psi_f    = K u + D du                                  (elastic backbone + damping)
    psi      = tau (generalized force of the cables, see ``cables``)

with ``V = -sum_k m_k g . p_k`` and elastic energy ``K |u|^2 / 2 = K theta^2 / 2``. These are
the nominal terms ``Q^, F^, E^`` of eq. (5)-(8); model error ``X`` is the controllers' business.
Everything is vectorised over arbitrary leading batch dimensions and over the mass points.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_model.kinematics import (
    backbone_point_derivatives,
    backbone_points,
    shape_functions,
)
from contiro_model.rig import RigParameters

FloatArray = NDArray[np.float64]

__all__ = ['NominalDynamics']


def _as_vector2(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise ValueError(f'{name} must have shape (..., 2), got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} contains NaN or inf')
    return arr


def _broadcast(*arrays: FloatArray) -> list[FloatArray]:
    try:
        return [np.asarray(a) for a in np.broadcast_arrays(*arrays)]
    except ValueError as error:
        shapes = ', '.join(str(a.shape) for a in arrays)
        raise ValueError(f'inputs do not broadcast: {shapes}') from error


def _scaled_identity_plus_outer(a: FloatArray, b: FloatArray, u: FloatArray) -> FloatArray:
    """``a I + b u u^T`` (..., 2, 2)."""
    out: FloatArray = a[..., None, None] * np.eye(2) + b[..., None, None] * (
        u[..., :, None] * u[..., None, :]
    )
    return out


class NominalDynamics:
    """Nominal rigid-body model of paper eq. (4) with lumped disk/payload masses.

    All methods take bending vectors ``u`` [rad], rates ``du`` [rad/s], accelerations ``ddu``
    [rad/s^2] and generalized forces ``tau`` [N m] of shape (..., 2), broadcast together.
    Inputs are checked for shape and finiteness (``ValueError``); the bending limit is *not*
    enforced here (use ``kinematics.validate_bending_vector`` where that matters).
    """

    def __init__(self, rig: RigParameters) -> None:
        self._rig = rig
        n = rig.disk_count
        fractions = np.arange(1, n + 1, dtype=np.float64) / n
        masses = np.full(n, rig.disk_mass_kg + rig.backbone_mass_kg / n, dtype=np.float64)
        masses[-1] += rig.payload_kg
        self._fractions = fractions
        self._masses = masses
        self._gravity = np.asarray(rig.gravity_m_s2, dtype=np.float64)
        self._length = rig.arm_length_m
        self._stiffness = rig.bending_stiffness_nm_per_rad
        self._damping = rig.bending_damping_nms_per_rad
        # One-entry cache of the static terms at the last single pose: a control cycle asks
        # for Q(u) and E(u) at the same u several times (law and disturbance observer).
        self._static_cache: tuple[tuple[float, float], tuple[FloatArray, FloatArray]] | None = None
        self._fractions.setflags(write=False)
        self._masses.setflags(write=False)
        self._gravity.setflags(write=False)

    # ------------------------------------------------------------------ parameters
    @property
    def rig(self) -> RigParameters:
        """The rig parameters this model was built from."""
        return self._rig

    @property
    def point_fractions(self) -> FloatArray:
        """Arc fractions ``s_k / L`` (M,) of the lumped mass points."""
        return self._fractions

    @property
    def point_masses_kg(self) -> FloatArray:
        """Lumped masses (M,) [kg] (disk + backbone share; payload added to the tip point)."""
        return self._masses

    @property
    def total_mass_kg(self) -> float:
        """Total moving mass [kg] (disks, backbone, payload)."""
        return float(np.sum(self._masses))

    def kernel_model(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(fractions, masses_kg, params)`` for the compiled kernels of ``kernels``.

        ``params = [L_m, K_nm_per_rad, D_nms_per_rad, g_x, g_y, g_z]``; fresh contiguous copies.
        """
        params = np.array(
            [self._length, self._stiffness, self._damping, *self._gravity], dtype=np.float64
        )
        return self._fractions.copy(), self._masses.copy(), params

    def with_payload(self, payload_kg: float) -> NominalDynamics:
        """The same model with another tip payload [kg] (``ValueError`` outside the rig range)."""
        return NominalDynamics(dataclasses.replace(self._rig, payload_kg=float(payload_kg)))

    # ------------------------------------------------------------------ internals
    def _kinematics(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return backbone_point_derivatives(u, self._fractions, self._length)

    def _terms(
        self, u: FloatArray, du: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Structured terms for validated, broadcast ``u`` and ``du``.

        With ``x_k = f_k^2 |u|^2`` and the shape functions ``C, S`` of ``kinematics`` every
        ``J_k`` is ``L f^2 [C I + 2 f^2 C' u u^T ; 2 f S' u^T]``, so the sums over the mass
        points collapse to scalars: ``Q = a I + b u u^T``, ``F du = c du + d u`` and
        ``E = -e g_xy - h u``. Returns ``(a, b, F du, E, psi_f)``; same values as the generic
        ``sum m J^T ...`` (checked by the tests), but a fraction of the work.
        """
        length = self._length
        f = self._fractions
        f2 = f * f
        m = self._masses
        q = np.sum(u * u, axis=-1)
        w = np.sum(u * du, axis=-1)
        v = np.sum(du * du, axis=-1)
        (c0, c1, c2), (_, s1, s2) = shape_functions(f2 * q[..., None], 2)
        mf2 = m * f2
        mf4 = mf2 * f2
        # Q = L^2 sum m f^4 [C^2 I + 4 f^2 (C C' + f^2 C'^2 |u|^2 + S'^2) u u^T]
        a = length * length * (c0 * c0) @ mf4
        b = 4.0 * length * length * ((c0 * c1 + f2 * c1 * c1 * q[..., None] + s1 * s1) @ (mf4 * f2))
        # acc_k = d2p_k[du, du] = L f^2 [alpha du + beta u ; gamma]
        w_ = w[..., None]
        alpha = 4.0 * f2 * c1 * w_
        beta = 2.0 * f2 * c1 * v[..., None] + 4.0 * f2 * f2 * c2 * w_ * w_
        gamma = 2.0 * f * (s1 * v[..., None] + 2.0 * f2 * s2 * w_ * w_)
        # J_k^T acc_k = L^2 f^4 [C alpha du
        #                        + (C beta + 2 f^2 C' (alpha w + beta q) + 2 f S' gamma) u]
        coef_du = length * length * (c0 * alpha) @ mf4
        coef_u = (
            length
            * length
            * (
                c0 * beta
                + 2.0 * f2 * c1 * (alpha * w_ + beta * q[..., None])
                + 2.0 * f * s1 * gamma
            )
            @ mf4
        )
        f_du = coef_du[..., None] * du + coef_u[..., None] * u
        g = self._gravity
        g_xy = g[:2]
        ug = u @ g_xy
        e_xy = length * (c0 @ mf2)
        e_u = length * ((2.0 * f2 * c1 * ug[..., None] + 2.0 * f * s1 * g[2]) @ mf2)
        e = -(e_xy[..., None] * g_xy) - e_u[..., None] * u
        psi_f = self._stiffness * u + self._damping * du
        return a, b, f_du, e, psi_f

    # ------------------------------------------------------------------ eq. (4) terms
    def _static_terms(self, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(a, b, E)`` of :meth:`_terms` at ``du = 0``; single poses are cached (last one)."""
        if u.shape != (2,):
            a, b, _, e, _ = self._terms(u, np.zeros_like(u))
            return a, b, e
        key = (float(u[0]), float(u[1]))
        cached = self._static_cache  # one read: another thread may replace it meanwhile
        if cached is None or cached[0] != key:
            a, b, _, e, _ = self._terms(u, np.zeros_like(u))
            cached = (key, (np.stack([a, b]), e))
            self._static_cache = cached
        (ab, e) = cached[1]
        return ab[0], ab[1], e.copy()

    def mass_matrix(self, u: ArrayLike) -> FloatArray:
        """Mass matrix ``Q(u)`` (..., 2, 2) [kg m^2], paper eq. (4): ``sum m_k J_k^T J_k``."""
        arr = _as_vector2(u, 'u')
        a, b, _ = self._static_terms(arr)
        return _scaled_identity_plus_outer(a, b, arr)

    def coriolis_matrix(self, u: ArrayLike, du: ArrayLike) -> FloatArray:
        """Coriolis/centrifugal matrix ``F(u, du)`` (..., 2, 2), paper eq. (4).

        ``F = sum m_k J_k^T Jdot_k``, so that ``Qdot - 2F`` is skew-symmetric.
        """
        arr, rate = _broadcast(_as_vector2(u, 'u'), _as_vector2(du, 'du'))
        _, jac, hess = self._kinematics(arr)
        jdot = np.einsum('...miab,...b->...mia', hess, rate)
        weighted = jac * self._masses[:, None, None]
        f: FloatArray = np.einsum('...mia,...mib->...ab', weighted, jdot)
        return f

    def gravity_vector(self, u: ArrayLike) -> FloatArray:
        """Gravity term ``E(u) = dV/du = -sum m_k J_k^T g`` (..., 2) [N m], paper eq. (4)."""
        arr = _as_vector2(u, 'u')
        return self._static_terms(arr)[2]

    def elastic_force(self, u: ArrayLike, du: ArrayLike) -> FloatArray:
        """Elastic/dissipative force ``psi_f = K u + D du`` (..., 2) [N m], paper eq. (4)."""
        arr, rate = _broadcast(_as_vector2(u, 'u'), _as_vector2(du, 'du'))
        out: FloatArray = self._stiffness * arr + self._damping * rate
        return out

    def forward_dynamics(self, u: ArrayLike, du: ArrayLike, tau: ArrayLike) -> FloatArray:
        """Accelerations ``ddu = Q^-1 (tau - F du - E - psi_f)`` (..., 2), paper eq. (4)."""
        arr, rate, force = _broadcast(
            _as_vector2(u, 'u'), _as_vector2(du, 'du'), _as_vector2(tau, 'tau')
        )
        return self._forward(arr, rate, force)

    def _forward(self, u: FloatArray, du: FloatArray, tau: FloatArray) -> FloatArray:
        a, b, f_du, e, psi_f = self._terms(u, du)
        # Q^-1 r for Q = a I + b u u^T (Sherman-Morrison; a > 0, a + b |u|^2 > 0).
        r = tau - f_du - e - psi_f
        q = np.sum(u * u, axis=-1)
        ur = np.sum(u * r, axis=-1)
        out: FloatArray = (r - (b * ur / (a + b * q))[..., None] * u) / a[..., None]
        return out

    def inverse_dynamics(self, u: ArrayLike, du: ArrayLike, ddu: ArrayLike) -> FloatArray:
        """Generalized force ``tau = Q ddu + F du + E + psi_f`` (..., 2) [N m], paper eq. (4)."""
        arr, rate, acc = _broadcast(
            _as_vector2(u, 'u'), _as_vector2(du, 'du'), _as_vector2(ddu, 'ddu')
        )
        a, b, f_du, e, psi_f = self._terms(arr, rate)
        q_acc = a[..., None] * acc + (b * np.sum(arr * acc, axis=-1))[..., None] * arr
        out: FloatArray = q_acc + f_du + e + psi_f
        return out

    def rk4_step(
        self, u: ArrayLike, du: ArrayLike, tau: ArrayLike, dt_s: float
    ) -> tuple[FloatArray, FloatArray]:
        """One classical Runge-Kutta step of eq. (4) with ``tau`` held over ``dt_s`` [s]."""
        dt = float(dt_s)
        if not math.isfinite(dt) or dt <= 0.0:
            raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
        u0, v0, force = _broadcast(
            _as_vector2(u, 'u'), _as_vector2(du, 'du'), _as_vector2(tau, 'tau')
        )
        half = 0.5 * dt
        a1 = self._forward(u0, v0, force)
        u2 = u0 + half * v0
        v2 = v0 + half * a1
        a2 = self._forward(u2, v2, force)
        u3 = u0 + half * v2
        v3 = v0 + half * a2
        a3 = self._forward(u3, v3, force)
        u4 = u0 + dt * v3
        v4 = v0 + dt * a3
        a4 = self._forward(u4, v4, force)
        sixth = dt / 6.0
        u_next = u0 + sixth * (v0 + 2.0 * v2 + 2.0 * v3 + v4)
        v_next = v0 + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return u_next, v_next

    def energy(self, u: ArrayLike, du: ArrayLike) -> FloatArray:
        """Total energy (...) [J]: ``du^T Q du / 2 + V_gravity + K |u|^2 / 2``.

        ``V_gravity = -sum m_k g . p_k`` (zero at the base height). Conserved by eq. (4)
        when ``tau = 0`` and ``D = 0``.
        """
        arr, rate = _broadcast(_as_vector2(u, 'u'), _as_vector2(du, 'du'))
        a, b, _, _, _ = self._terms(arr, rate)
        speed_u = np.sum(arr * rate, axis=-1)
        kinetic = 0.5 * (a * np.sum(rate * rate, axis=-1) + b * speed_u * speed_u)
        points = backbone_points(arr, self._fractions, self._length)
        potential = -np.einsum('...mi,m,i->...', points, self._masses, self._gravity)
        elastic = 0.5 * self._stiffness * np.sum(arr * arr, axis=-1)
        out: FloatArray = kinetic + potential + elastic
        return out

    # ------------------------------------------------------------------ per-sample reference
    def reference_terms(
        self, u: ArrayLike, du: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Single-sample ``(Q, F, E, psi_f)`` by an explicit loop over the mass points.

        A deliberately plain code path (one point at a time, ``np.outer``) for tests and
        benchmarks; ``u`` and ``du`` must have shape (2,).
        """
        arr = _as_vector2(u, 'u')
        rate = _as_vector2(du, 'du')
        if arr.shape != (2,) or rate.shape != (2,):
            raise ValueError('reference_terms takes single samples of shape (2,)')
        q = np.zeros((2, 2))
        f = np.zeros((2, 2))
        e = np.zeros(2)
        for fraction, mass in zip(self._fractions, self._masses, strict=True):
            _, jac_k, hess_k = backbone_point_derivatives(arr, [fraction], self._length)
            jac = jac_k[0]
            jdot = hess_k[0] @ rate
            q += mass * jac.T @ jac
            f += mass * jac.T @ jdot
            e -= mass * jac.T @ self._gravity
        psi_f = self._stiffness * arr + self._damping * rate
        return q, f, e, psi_f

    def reference_forward_dynamics(self, u: ArrayLike, du: ArrayLike, tau: ArrayLike) -> FloatArray:
        """Single-sample forward dynamics via ``reference_terms`` and ``np.linalg.solve``."""
        force = _as_vector2(tau, 'tau')
        if force.shape != (2,):
            raise ValueError('reference_forward_dynamics takes tau of shape (2,)')
        q, f, e, psi_f = self.reference_terms(u, du)
        rate = np.asarray(du, dtype=np.float64)
        out: FloatArray = np.asarray(np.linalg.solve(q, force - f @ rate - e - psi_f), np.float64)
        return out
