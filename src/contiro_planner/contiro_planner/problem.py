"""The planning problem shared by STO-MPC and its GO-MPC / APF-MPC baselines (ROS-free).

Everything the three planners have in common lives here, so that they solve *the same*
problem and differ only in the solver:

* :class:`ObstaclePrediction`: one obstacle estimate (position, velocity, their covariances) and
  its constant-velocity prediction over the horizon (paper eq. (9), ``xi = 0``).
* :class:`PlannerConfig`: horizon, cost weights, limits, chance-constraint confidence.
* :class:`Plan` / :class:`PlanStats`: what every planner returns.
* :class:`Planner`: the protocol of the three planners (``plan`` and ``reset``).
* :class:`ProblemContext` / :class:`TrajectoryEvaluator`: the batched rollout model (kinematic
  double integrator in the bending vector ``u``) and the cost / constraint evaluation over
  ``(K, N)`` sample-steps, written once and used by all three planners.

Coordinates (contract): bending vector ``u = theta [cos alpha, sin alpha]`` (rad), world = arm
base, +z along the straight backbone; SI units everywhere.

Control parameterisation: the control is the joint acceleration ``ddu`` (rad/s^2) of the
bending vector, piecewise constant over each step ``dt``; the rollout is the exact
double-integrator update ``du_{k+1} = du_k + ddu_k dt``,
``u_{k+1} = u_k + (du_k + du_{k+1}) dt / 2``. Joint-speed saturation is applied inside the
rollout (per component, the cable pairs of the rig are along x and y), the effective
acceleration is recomputed from the saturated speeds, and the bending limit ``|u| <= theta_max``
is enforced by radial projection (both are also penalised, so the optimiser avoids them).

Backbone geometry: constant curvature (paper eq. (1), :mod:`contiro_model.kinematics`). The
point at arc fraction ``f`` is ``p = (c_xy u_x, c_xy u_y, c_z)`` with
``c_xy = L f^2 C(f^2 |u|^2) = 2 L sin^2(f theta / 2) / theta^2`` and
``c_z = L f S(f^2 |u|^2) = L sin(f theta) / theta``; ``|p|^2 = 2 L c_xy``, so the squared
distance to an obstacle centre ``o`` is ``c_xy (2 L - 2 u . o_xy) - 2 o_z c_z + |o|^2``: a
factored form that needs no 3-D point arrays (the tests check it against
``contiro_model.kinematics.backbone_points``).

Collision bodies: the arm is a tube of radius ``r_disk`` around the backbone. It is covered by
``M`` spheres centred at the arc fractions ``(i + 1/2) / M`` (plus one at the tip), of radius
``sqrt(r_disk^2 + (L / 2M)^2)``: a sphere of that radius contains the tube piece of length
``L / M`` around its centre, so sphere clearance >= c implies tube clearance >= c.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from statistics import NormalDist
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_model import kinematics
from contiro_model.rig import RigParameters
from contiro_planner import kernels as kn

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = [
    'MAX_HORIZON_S',
    'NLP_SOLVERS',
    'ObstaclePrediction',
    'Plan',
    'PlanStats',
    'Planner',
    'PlannerConfig',
    'ProblemContext',
    'ReferenceLike',
    'TabulatedReference',
    'TrajectoryEvaluator',
    'Workspace',
    'build_plan',
    'chance_quantile',
    'collision_fractions',
    'config_value_error',
    'covering_radius_m',
    'evaluate_controls',
    'rollout',
    'stopping_controls',
    'stopping_plan',
    'validate_state',
]

MAX_HORIZON_S = 5.0
"""Longest prediction horizon N dt supported [s] (the paper's 1-5 s)."""

SIGMA_EQ11_M2 = 0.06
"""sigma of paper eq. (10)-(11) [m^2] (the paper's value)."""

_THETA_GUARD_RAD = 1e-9

#: Solvers of the NLP baselines (GO-MPC, APF-MPC; ``go_mpc.GoMpcConfig.solver``): here so that
#: the replanner node can name them without importing CasADi.
NLP_SOLVERS = ('ipopt', 'sqp_rti')


# --------------------------------------------------------------------------- inputs
@runtime_checkable
class ReferenceLike(Protocol):
    """What the planners need of a reference (``contiro_model.references.Reference`` fits)."""

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(u, du, ddu)`` at times ``t_s`` (...,), each (..., 2) [rad, rad/s, rad/s^2]."""
        ...


def _vector(value: ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f'{name} must have shape {shape}, got {arr.shape}')
    if not np.isfinite(arr).all():  # the method: np.all's dispatch costs more on (3,) arrays
        raise ValueError(f'{name} contains NaN or inf')
    return arr


def _psd_symmetric(cov: FloatArray) -> tuple[bool, bool]:
    """(symmetric, positive semi-definite) of a finite (3, 3) covariance, as
    ``np.allclose(cov, cov.T, rtol=1e-9, atol=1e-15)`` and ``min eig >= -1e-12 max(1, max)``;
    a diagonal covariance (the usual message) skips the eigendecomposition."""
    transposed = cov.T
    symmetric = bool((np.abs(cov - transposed) <= 1e-15 + 1e-9 * np.abs(transposed)).all())
    if not symmetric:
        return False, False
    floor = -1e-12 * max(1.0, float(cov.max()))
    d = cov.diagonal()
    if not (cov - np.diag(d)).any():
        return True, float(d.min()) >= floor
    return True, float(np.linalg.eigvalsh(cov)[0]) >= floor


@dataclass(frozen=True, eq=False)
class ObstaclePrediction:
    """One obstacle estimate: a sphere with Gaussian position uncertainty (world frame).

    ``position_m`` (3,) and ``velocity_m_s`` (3,) are the estimate at ``stamp_s``;
    ``position_cov_m2`` / ``velocity_cov_m2_s2`` (3, 3) their covariances (symmetric, PSD).
    The prediction is paper eq. (9) with ``xi = 0`` (constant velocity):
    ``o(t) = p + (t - stamp) v``, ``Sigma(t) = Sigma_p + (t - stamp)^2 Sigma_v`` (for
    ``t >= stamp``; the position is extrapolated backwards but the covariance is not shrunk).
    Raises ``ValueError`` for non-finite or ill-shaped values, a radius <= 0 or a covariance
    that is not symmetric PSD.
    """

    position_m: FloatArray
    velocity_m_s: FloatArray
    radius_m: float
    stamp_s: float = 0.0
    position_cov_m2: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    velocity_cov_m2_s2: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    obstacle_id: str = ''

    def __post_init__(self) -> None:
        name = f'obstacle {self.obstacle_id!r}' if self.obstacle_id else 'obstacle'
        object.__setattr__(self, 'position_m', _vector(self.position_m, (3,), f'{name} position_m'))
        object.__setattr__(
            self, 'velocity_m_s', _vector(self.velocity_m_s, (3,), f'{name} velocity_m_s')
        )
        for attr in ('position_cov_m2', 'velocity_cov_m2_s2'):
            cov = _vector(getattr(self, attr), (3, 3), f'{name} {attr}')
            symmetric, psd = _psd_symmetric(cov)
            if not symmetric:
                raise ValueError(f'{name} {attr} is not symmetric')
            if not psd:
                raise ValueError(f'{name} {attr} is not positive semi-definite')
            object.__setattr__(self, attr, 0.5 * (cov + cov.T))
        radius = float(self.radius_m)
        if not math.isfinite(radius) or radius <= 0.0:
            raise ValueError(f'{name} radius_m must be finite and > 0, got {self.radius_m!r}')
        object.__setattr__(self, 'radius_m', radius)
        stamp = float(self.stamp_s)
        if not math.isfinite(stamp):
            raise ValueError(f'{name} stamp_s must be finite, got {self.stamp_s!r}')
        object.__setattr__(self, 'stamp_s', stamp)
        for arr in (self.position_m, self.velocity_m_s, self.position_cov_m2):
            arr.setflags(write=False)
        self.velocity_cov_m2_s2.setflags(write=False)

    @classmethod
    def derived(
        cls,
        source: ObstaclePrediction,
        position_m: FloatArray,
        velocity_m_s: FloatArray,
        radius_m: float,
        obstacle_id: str,
    ) -> ObstaclePrediction:
        """A prediction sharing ``source``'s stamp and (validated, read-only) covariances, with
        the given finite (3,) position / velocity and radius > 0, built without re-validating:
        the replanner derives the spheres of a post from a checked message every cycle."""
        out = object.__new__(cls)
        for attr, value in (
            ('position_m', position_m),
            ('velocity_m_s', velocity_m_s),
            ('radius_m', float(radius_m)),
            ('stamp_s', source.stamp_s),
            ('position_cov_m2', source.position_cov_m2),
            ('velocity_cov_m2_s2', source.velocity_cov_m2_s2),
            ('obstacle_id', obstacle_id),
        ):
            object.__setattr__(out, attr, value)
        position_m.setflags(write=False)
        velocity_m_s.setflags(write=False)
        return out

    def predict(self, times_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Centres (T, 3) [m] and position covariances (T, 3, 3) [m^2] at ``times_s`` (T,)."""
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        tau = t - self.stamp_s
        centres = self.position_m + tau[:, None] * self.velocity_m_s
        tau_pos = np.maximum(tau, 0.0)
        cov = self.position_cov_m2 + (tau_pos * tau_pos)[:, None, None] * self.velocity_cov_m2_s2
        return centres, cov


def validate_state(
    t_s: float, u: ArrayLike, du: ArrayLike, max_bending_rad: float, tolerance_rad: float
) -> tuple[float, FloatArray, FloatArray]:
    """Check the planner input state; returns ``(t, u, du)`` as float / (2,) arrays.

    Raises ``ValueError`` for non-finite values, wrong shapes, or ``|u|`` beyond the bending
    limit by more than ``tolerance_rad`` (a state estimate marginally past it is accepted).
    """
    t = float(t_s)
    if not math.isfinite(t):
        raise ValueError(f't_s must be finite, got {t_s!r}')
    u_arr = _vector(u, (2,), 'u')
    du_arr = _vector(du, (2,), 'du')
    theta = float(np.hypot(u_arr[0], u_arr[1]))
    if theta > max_bending_rad + tolerance_rad:
        raise ValueError(
            f'state |u| = {theta:.6g} rad exceeds the bending limit {max_bending_rad:.6g} rad'
        )
    return t, u_arr, du_arr


def validate_obstacles(obstacles: Sequence[ObstaclePrediction]) -> None:
    """Re-check obstacle arrays (they are read-only, but a caller may pass foreign objects)."""
    attrs = ('position_m', 'velocity_m_s', 'position_cov_m2', 'velocity_cov_m2_s2')
    for index, obstacle in enumerate(obstacles):
        if not isinstance(obstacle, ObstaclePrediction):
            raise ValueError(f'obstacles[{index}] is not an ObstaclePrediction')
    if not obstacles:
        return
    values = np.concatenate([getattr(o, attr).ravel() for o in obstacles for attr in attrs])
    if np.isfinite(values).all():
        return  # one check for all (the usual case); else find the culprit for the message
    for index, obstacle in enumerate(obstacles):
        for attr in attrs:
            if not np.all(np.isfinite(getattr(obstacle, attr))):
                raise ValueError(f'obstacles[{index}].{attr} contains NaN or inf')


# --------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class PlannerConfig:
    """Problem definition shared by all planners (same model, weights, horizon, limits).

    ``None`` means "from the rig": horizon ``rig.mpc_horizon_steps``, step ``rig.mpc_step_s``,
    bending limit ``rig.max_bending_rad``, arm radius ``rig.disk_diameter_m / 2``, joint speed
    limit ``speed_derating * servo_max_speed * pulley_radius / cable_hole_radius`` (the servo
    no-load speed mapped through the cable map of the contract, |dl_i/dt| = r |b_i . du|).
    Weights are per horizon step; cost units are dimensionless.
    """

    horizon_steps: int | None = None
    step_s: float | None = None
    # --- tracking (reference) ---
    tip_weight_per_m2: float = 1.0e3
    joint_weight_per_rad2: float = 50.0
    joint_rate_weight_s2_per_rad2: float = 0.5
    terminal_factor: float = 5.0
    # --- effort / smoothness ---
    effort_weight_s4_per_rad2: float = 1.0e-3
    smoothness_weight_s4_per_rad2: float = 2.0e-3
    # --- obstacles: paper eq. (10)-(11) and the chance constraint ---
    obstacle_weight: float = 0.2  # A_o of eq. (10)-(11)
    influence_distance_m: float = 0.05  # d_min of eq. (11) (surface clearance)
    safety_distance_m: float = 0.01  # d_safe: required surface clearance before uncertainty
    confidence: float = 0.95  # chance-constraint level 1 - delta per step and obstacle
    chance_weight_per_m2: float = 1.0e5
    violation_cost: float = 100.0  # added once per violating (step, obstacle)
    collision_points: int = 8  # covering spheres along the backbone (plus one at the tip)
    arm_radius_m: float | None = None
    # --- limits ---
    max_bending_rad: float | None = None
    joint_speed_limit_rad_s: float | None = None
    speed_derating: float = 0.5
    joint_accel_limit_rad_s2: float = 10.0
    tip_accel_limit_m_s2: float = 2.0
    curvature_weight_per_rad2: float = 1.0e4
    speed_weight_s2_per_rad2: float = 1.0e3
    tip_accel_weight_s4_per_m2: float = 10.0
    state_tolerance_rad: float = 0.05
    escape_when_violating: bool = True  # start already inside a margin: best sample, not stop
    # --- dynamic feasibility (reporting) ---
    check_torque: bool = True

    def __post_init__(self) -> None:
        positive = (
            'tip_weight_per_m2',
            'joint_accel_limit_rad_s2',
            'tip_accel_limit_m_s2',
            'speed_derating',
        )
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None or isinstance(value, bool | str):
                continue
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f'{f.name} must be a finite number, got {value!r}')
            if value < 0:
                raise ValueError(f'{f.name} must be >= 0, got {value!r}')
            if f.name in positive and value <= 0:
                raise ValueError(f'{f.name} must be > 0, got {value!r}')
        if self.horizon_steps is not None and (
            not isinstance(self.horizon_steps, int) or self.horizon_steps < 2
        ):
            raise ValueError(f'horizon_steps must be an integer >= 2, got {self.horizon_steps!r}')
        if self.step_s is not None and self.step_s <= 0:
            raise ValueError(f'step_s must be > 0, got {self.step_s!r}')
        if not 0.5 < self.confidence < 1.0:
            raise ValueError(f'confidence must be in (0.5, 1), got {self.confidence!r}')
        if not isinstance(self.collision_points, int) or not 1 <= self.collision_points <= 64:
            raise ValueError(
                f'collision_points must be an integer in [1, 64], got {self.collision_points!r}'
            )
        for name in ('arm_radius_m', 'max_bending_rad', 'joint_speed_limit_rad_s'):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f'{name} must be > 0, got {value!r}')


def config_value_error(cls: type, params: dict[str, Any]) -> None:
    """Raise ``ValueError`` naming the keys of ``params`` that ``cls`` (a dataclass) lacks."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f'unknown {cls.__name__} parameter(s): {", ".join(unknown)}')


_STANDARD_NORMAL = NormalDist()


def chance_quantile(confidence: float) -> float:
    """z = Phi^-1(confidence): deterministic margin factor of a Gaussian chance constraint."""
    # stdlib inverse normal CDF (Wichura's AS241, ~1e-16): scipy.special costs ~11 MB resident
    return _STANDARD_NORMAL.inv_cdf(confidence)


def collision_fractions(points: int) -> FloatArray:
    """Arc fractions of the covering spheres: ``(i + 1/2) / M`` for i < M, then the tip (1)."""
    return np.append((np.arange(points) + 0.5) / points, 1.0)


def covering_radius_m(arm_radius_m: float, length_m: float, points: int) -> float:
    """Radius of a sphere covering a tube piece of radius ``r`` and length ``L / M``."""
    return math.hypot(arm_radius_m, 0.5 * length_m / points)


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class PlanStats:
    """Solver statistics of one ``plan`` call."""

    solve_time_s: float
    num_samples: int = 0  # K (sampling planners), 0 for NLP planners
    num_violating_samples: int = 0  # samples breaking a chance constraint (last iteration)
    iterations: int = 0  # sampling iterations or NLP iterations
    effective_sample_size: float = 0.0
    used_fallback: bool = False  # RRT initial trajectory used
    status: str = ''
    ns_per_sample_step: float = 0.0
    max_torque_nm: float = float('nan')
    torque_ok: bool = True


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned trajectory over the horizon: N + 1 knots from the current state.

    ``times_s`` (N+1,), ``u`` / ``du`` / ``ddu`` (N+1, 2) [rad, rad/s, rad/s^2] (``ddu[k]``
    is the constant acceleration from knot k to k+1, the last one is repeated), ``tip_m``
    (N+1, 3). ``min_clearance_m``: smallest surface distance between the arm's covering
    spheres and an obstacle over knots 1..N (``inf`` without obstacles); ``min_margin_m``: the
    smallest clearance minus the required chance-constrained margin (``>= 0`` when all
    constraints hold). ``feasible`` is False for the safe stopping plan.
    """

    times_s: FloatArray
    u: FloatArray
    du: FloatArray
    ddu: FloatArray
    tip_m: FloatArray
    cost: float
    min_clearance_m: float
    min_margin_m: float
    feasible: bool
    stats: PlanStats
    planner: str = ''


@runtime_checkable
class Planner(Protocol):
    """Common interface of STO-MPC, GO-MPC and APF-MPC (the replanner node calls these)."""

    @property
    def name(self) -> str:
        """'sto_mpc', 'go_mpc' or 'apf_mpc'."""
        ...

    @property
    def horizon_steps(self) -> int:
        """N."""
        ...

    @property
    def step_s(self) -> float:
        """dt [s]."""
        ...

    def plan(
        self,
        t_s: float,
        u: ArrayLike,
        du: ArrayLike,
        reference: ReferenceLike,
        obstacles: Sequence[ObstaclePrediction],
    ) -> Plan:
        """Plan from state ``(u, du)`` at time ``t_s``; ValueError on non-finite input."""
        ...

    def reset(self) -> None:
        """Forget the warm start (and re-seed a sampling planner)."""
        ...


# --------------------------------------------------------------------------- rollout
class Workspace:
    """Reusable arrays of the hot path, one set per (N, K): no large allocation per call.

    ``buf(name, shape, dtype)`` returns the same array for the same name on every call (large
    temporaries would otherwise be fresh ``mmap`` pages each cycle, doubling the solve time).
    """

    def __init__(self, steps: int, samples: int, dtype: type = np.float64) -> None:
        self.steps = steps
        self.samples = samples
        self.dtype = dtype
        self._arrays: dict[str, NDArray[Any]] = {}

    def buf(self, name: str, shape: tuple[int, ...], dtype: type | None = None) -> NDArray[Any]:
        """The buffer ``name`` (float: the workspace dtype, float64 or float32)."""
        dtype = self.dtype if dtype is None else dtype
        arr = self._arrays.get(name)
        if arr is None or arr.shape != shape or arr.dtype != dtype:
            arr = np.empty(shape, dtype=dtype)
            self._arrays[name] = arr
        return arr


@functools.lru_cache(maxsize=16)
def _integration_matrices(
    steps: int, dt_s: float, dtype: type = np.float64
) -> tuple[NDArray[Any], NDArray[Any]]:
    """``S`` (N, N): ``du_k = du0 + (S ddu)_k``; ``G`` (N, N): trapezoid sum of knot speeds."""
    lower = np.tril(np.ones((steps, steps)))
    speed: NDArray[Any] = (dt_s * lower).astype(dtype)
    trap: NDArray[Any] = (dt_s * lower - 0.5 * dt_s * np.eye(steps)).astype(dtype)
    speed.setflags(write=False)
    trap.setflags(write=False)
    return speed, trap


@functools.lru_cache(maxsize=16)
def _difference_matrices(steps: int, dtype: type) -> tuple[NDArray[Any], NDArray[Any]]:
    """First differences (N, N) of knots 0..N-1 (row 0 keeps x_0) and second differences
    (N-1, N) of knots 1..N centred on knots 1..N-1 (row 0 misses the knot-0 term)."""
    first = np.eye(steps) - np.eye(steps, k=-1)
    second = np.zeros((steps - 1, steps))
    for k in range(steps - 1):
        second[k, k + 1] = 1.0
        second[k, k] = -2.0
        if k > 0:
            second[k, k - 1] = 1.0
    a: NDArray[Any] = first.astype(dtype)
    b: NDArray[Any] = second.astype(dtype)
    a.setflags(write=False)
    b.setflags(write=False)
    return a, b


def rollout(
    u0: FloatArray,
    du0: FloatArray,
    ddu: FloatArray,
    dt_s: float,
    speed_limit_rad_s: float,
    max_bending_rad: float,
    ws: Workspace | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Batched double-integrator rollout of controls ``ddu`` (2, N, K) from (u0, du0) (2,).

    Component-major layout (axis, step, sample): every operation is on contiguous (N, K)
    planes and the sums along the horizon are small GEMMs. Returns ``u`` (2, N, K) and ``du``
    (2, N, K) at knots 1..N, the effective controls (2, N, K) after speed saturation, the
    speed excess (K,) (sum of squares of the saturated part, rad^2/s^2) and the bending excess
    (K,) (sum of squares of ``|u| - theta_max > 0`` before projection, rad^2). With a
    :class:`Workspace` the returned arrays are its buffers (valid until its next use).
    """
    _, steps, samples = ddu.shape
    ws = ws or Workspace(steps, samples, ddu.dtype.type)
    shape = (2, steps, samples)
    plane = (steps, samples)
    speed_mat, trap_mat = _integration_matrices(steps, float(dt_s), ws.dtype)
    du_raw = np.matmul(speed_mat, ddu, out=ws.buf('r_du_raw', shape))
    du_raw += du0.astype(ws.dtype)[:, None, None]
    du = np.clip(du_raw, -speed_limit_rad_s, speed_limit_rad_s, out=ws.buf('r_du', shape))
    du_raw -= du
    du_raw *= du_raw
    du_raw[0] += du_raw[1]
    speed_excess = du_raw[0].sum(axis=0)
    # effective acceleration from the saturated speeds
    eff = ws.buf('r_eff', shape)
    np.subtract(du[:, 0], du0.astype(ws.dtype)[:, None], out=eff[:, 0])
    np.subtract(du[:, 1:], du[:, :-1], out=eff[:, 1:])
    eff *= 1.0 / dt_s
    # trapezoid (exact for piecewise-constant acceleration)
    u = np.matmul(trap_mat, du, out=ws.buf('r_u', shape))
    u += (u0 + 0.5 * dt_s * du0).astype(ws.dtype)[:, None, None]
    q = np.multiply(u[0], u[0], out=ws.buf('r_q', plane))
    tmp = np.multiply(u[1], u[1], out=ws.buf('r_tmp', plane))
    q += tmp
    limit2 = max_bending_rad * max_bending_rad
    over = np.greater(q, limit2, out=ws.buf('r_over', plane, np.bool_))
    bend_excess = np.zeros(samples)
    hit = np.flatnonzero(np.any(over, axis=0))
    if hit.size:  # rare: project onto |u| = theta_max, drop the outward speed (those samples)
        q_hit = q[:, hit].astype(np.float64)
        over_hit = over[:, hit]
        theta = np.sqrt(q_hit)
        excess = np.where(over_hit, theta - max_bending_rad, 0.0)
        bend_excess[hit] = np.sum(excess * excess, axis=0)
        scale = np.where(over_hit, max_bending_rad / np.maximum(theta, _THETA_GUARD_RAD), 1.0)
        u_hit = u[:, :, hit] * scale
        du_hit = du[:, :, hit]
        radial = (du_hit[0] * u_hit[0] + du_hit[1] * u_hit[1]) / np.maximum(
            q_hit * scale * scale, 1e-30
        )
        radial = np.where(over_hit & (radial > 0.0), radial, 0.0)
        u[:, :, hit] = u_hit
        du[:, :, hit] = du_hit - radial * u_hit
    return u, du, eff, speed_excess, bend_excess


def stopping_controls(
    du0: FloatArray, steps: int, dt_s: float, accel_limit_rad_s2: float
) -> FloatArray:
    """Controls (N, 2) that brake ``du0`` to rest along ``-du0`` at the acceleration limit.

    The per-step speed change is ``min(a_max dt, |du|)``, so the arm comes exactly to rest.
    """
    speed = float(np.hypot(du0[0], du0[1]))
    out = np.zeros((steps, 2))
    if speed == 0.0:
        return out
    direction = du0 / speed
    remaining = speed
    for k in range(steps):
        dv = min(accel_limit_rad_s2 * dt_s, remaining)
        out[k] = -direction * (dv / dt_s)
        remaining -= dv
        if remaining <= 0.0:
            break
    return out


# --------------------------------------------------------------------------- evaluation
@dataclass(frozen=True, eq=False)
class ProblemContext:
    """Per-call data: state, reference over the horizon and predicted obstacles."""

    t_s: float
    times_s: FloatArray  # (N+1,)
    u0: FloatArray  # (2,)
    du0: FloatArray  # (2,)
    prev_ddu: FloatArray  # (2,) last applied control
    u_ref: FloatArray  # (N+1, 2)
    du_ref: FloatArray  # (N+1, 2)
    ddu_ref: FloatArray  # (N+1, 2)
    tip_ref: FloatArray  # (N+1, 3)
    tip0: FloatArray  # (3,)
    u_ref_cm: FloatArray  # (2, N, 1) knots 1..N, component-major
    du_ref_cm: FloatArray  # (2, N, 1)
    tip_ref_cm: FloatArray  # (3, N, 1)
    obstacle_centres: FloatArray  # (N, J, 3) at knots 1..N
    obstacle_cov: FloatArray  # (N, J, 3, 3)
    obstacle_radii: FloatArray  # (J,)
    base_margin: FloatArray  # (J,) r_o + R_arm + d_safe: centre distance needed without noise
    sigma_max: FloatArray  # (N, J) sqrt of the largest covariance eigenvalue [m]
    isotropic: BoolArray  # (J,) covariance a multiple of I at every step (sigma_n = sigma_max)
    obstacle_bz32: NDArray[np.float32]  # (N, J) -2 o_z
    obstacle_norm2: FloatArray  # (N, J) |o|^2
    start_slack_m: float  # clearance minus required margin at knot 0 (inf without obstacles)
    kernel_refs: FloatArray  # (N, 7) u_ref, du_ref, tip_ref at knots 1..N (compiled path)

    @property
    def num_obstacles(self) -> int:
        return int(self.obstacle_radii.shape[0])


@dataclass
class Evaluation:
    """Per-sample results of :meth:`TrajectoryEvaluator.evaluate`: (K,) arrays, tip (3, N, K)."""

    cost: FloatArray
    violations: NDArray[np.int64]  # number of violating (step, obstacle) pairs per sample
    min_clearance_m: FloatArray  # surface clearance of the covering spheres
    min_margin_m: FloatArray  # clearance minus required margin (>= 0: chance constraints hold)
    tip: FloatArray  # (3, N, K)


class TrajectoryEvaluator:
    """Cost and constraints of rolled-out trajectories, batched over (K, N) sample-steps.

    Costs per sample (sum over knots k = 1..N, the last weighted ``terminal_factor``):

    * tracking: ``w_tip |p_tip - p_tip,ref|^2 + w_u |u - u_ref|^2 + w_du |du - du_ref|^2``
    * effort / smoothness: ``w_ddu |ddu_k|^2 + w_s |ddu_k - ddu_{k-1}|^2`` (k = 0..N-1,
      ``ddu_{-1}`` the last applied control)
    * obstacle cost of paper eq. (10)-(11): ``A_o / (d^2 + 0.06)`` if ``d <= d_min``, with
      ``d`` the surface clearance between the arm (closest covering sphere) and the obstacle at
      its predicted position (eq. (9)); ``continuous_eq11`` subtracts the value at ``d_min``
      so that the term is continuous (for the gradient-based baselines)
    * chance constraint per step and obstacle (Sec. 2.2 (1)):
      ``clearance >= d_safe + z sigma_n``, ``z = Phi^-1(confidence)``,
      ``sigma_n = sqrt(n^T Sigma n)`` along the line of sight ``n`` from the obstacle to the
      closest point; violation ``v > 0`` costs ``w_cc v^2 + violation_cost``
    * limits: bending excess and speed excess (from :func:`rollout`), tip acceleration
      ``|p_{k+1} - 2 p_k + p_{k-1}| / dt^2 > a_max`` (residual-vibration limit), each
      ``w * excess^2``.
    """

    def __init__(self, config: PlannerConfig, rig: RigParameters) -> None:
        self.config = config
        self.rig = rig
        self.length_m = rig.arm_length_m
        self.horizon_steps = (
            rig.mpc_horizon_steps if config.horizon_steps is None else config.horizon_steps
        )
        self.step_s = rig.mpc_step_s if config.step_s is None else config.step_s
        if self.horizon_steps < 2:
            raise ValueError(f'horizon_steps must be >= 2, got {self.horizon_steps}')
        if self.horizon_steps * self.step_s > MAX_HORIZON_S + 1e-9:
            raise ValueError(
                f'horizon {self.horizon_steps} x {self.step_s} s exceeds {MAX_HORIZON_S} s'
            )
        self.max_bending_rad = (
            rig.max_bending_rad if config.max_bending_rad is None else config.max_bending_rad
        )
        self.speed_limit_rad_s = (
            config.speed_derating
            * rig.servo_max_speed_rad_s
            * rig.pulley_radius_m
            / rig.cable_hole_radius_m
            if config.joint_speed_limit_rad_s is None
            else config.joint_speed_limit_rad_s
        )
        self.accel_limit_rad_s2 = config.joint_accel_limit_rad_s2
        self.arm_radius_m = (
            0.5 * rig.disk_diameter_m if config.arm_radius_m is None else config.arm_radius_m
        )
        self.fractions = collision_fractions(config.collision_points)
        self.sphere_radius_m = covering_radius_m(
            self.arm_radius_m, self.length_m, config.collision_points
        )
        self.z_quantile = chance_quantile(config.confidence)
        n = self.horizon_steps
        weights = np.ones(n)
        weights[-1] = config.terminal_factor
        self.step_weights = weights
        self._half_fractions = 0.5 * self.fractions
        self._half_fractions32 = self._half_fractions.astype(np.float32)
        self._workspaces: dict[tuple[int, int, type], Workspace] = {}

    # ---------------------------------------------------------------- context
    def context(
        self,
        t_s: float,
        u0: FloatArray,
        du0: FloatArray,
        prev_ddu: FloatArray,
        reference: ReferenceLike,
        obstacles: Sequence[ObstaclePrediction],
    ) -> ProblemContext:
        """Sample the reference and predict the obstacles over the horizon."""
        n = self.horizon_steps
        times: FloatArray = t_s + self.step_s * np.arange(n + 1, dtype=np.float64)
        u_ref, du_ref, ddu_ref = (np.asarray(a, dtype=np.float64) for a in reference.sample(times))
        for name, arr in (('u', u_ref), ('du', du_ref), ('ddu', ddu_ref)):
            if arr.shape != (n + 1, 2) or not np.isfinite(arr).all():
                raise ValueError(f'reference {name} must be finite with shape {(n + 1, 2)}')
        tips = np.empty((n + 2, 3))
        kn.tip_positions(np.vstack([u0, u_ref]), self.length_m, tips)  # paper eq. (1)
        tip0, tip_ref = tips[0], tips[1:]
        j = len(obstacles)
        # eq. (9) for all obstacles at once (one array op per quantity, not per obstacle)
        position = np.array([o.position_m for o in obstacles]).reshape(j, 3)
        velocity = np.array([o.velocity_m_s for o in obstacles]).reshape(j, 3)
        position_cov = np.array([o.position_cov_m2 for o in obstacles]).reshape(j, 3, 3)
        velocity_cov = np.array([o.velocity_cov_m2_s2 for o in obstacles]).reshape(j, 3, 3)
        radii = np.array([o.radius_m for o in obstacles], dtype=np.float64).reshape(j)
        stamps = np.array([o.stamp_s for o in obstacles], dtype=np.float64).reshape(j)
        tau = times[:, None] - stamps  # (N+1, J)
        centres_all = position + tau[:, :, None] * velocity  # (N+1, J, 3)
        tau_pos = np.maximum(tau, 0.0)
        cov_all = position_cov + (tau_pos * tau_pos)[:, :, None, None] * velocity_cov
        centres = np.ascontiguousarray(centres_all[1:])
        cov = np.ascontiguousarray(cov_all[1:])
        base = radii + self.sphere_radius_m + self.config.safety_distance_m
        diag = cov[:, :, 0, 0]  # (N, J)
        off = np.abs(cov - diag[:, :, None, None] * np.eye(3)).reshape(n, j, 9)
        iso: BoolArray = (off.max(axis=2) <= 1e-15).all(axis=0)
        var = diag.copy()
        if not iso.all():
            var[:, ~iso] = np.linalg.eigvalsh(cov[:, ~iso])[..., -1]
        sigma_max = np.sqrt(np.maximum(var, 0.0))
        start_slack = math.inf
        if j:
            c_xy0, c_z0 = self.coefficients(u0)
            p0 = np.concatenate([c_xy0[:, None] * u0, c_z0[:, None]], axis=1)  # (P, 3)
            dist = np.min(np.linalg.norm(p0[:, None] - centres_all[0][None], axis=2), axis=0)
            var0 = cov_all[0][:, 0, 0].copy()  # isotropic at knots 1..N: so at knot 0
            if not iso.all():
                var0[~iso] = np.linalg.eigvalsh(cov_all[0][~iso])[:, -1]
            sigma0 = np.sqrt(np.maximum(var0, 0.0))
            slack0 = (
                dist
                - radii
                - self.sphere_radius_m
                - self.config.safety_distance_m
                - self.z_quantile * sigma0
            )
            start_slack = float(np.min(slack0))
        return ProblemContext(
            t_s=t_s,
            times_s=times,
            u0=u0,
            du0=du0,
            prev_ddu=prev_ddu,
            u_ref=u_ref,
            du_ref=du_ref,
            ddu_ref=ddu_ref,
            tip_ref=tip_ref,
            tip0=tip0,
            u_ref_cm=np.ascontiguousarray(u_ref[1:].T[:, :, None]),
            du_ref_cm=np.ascontiguousarray(du_ref[1:].T[:, :, None]),
            tip_ref_cm=np.ascontiguousarray(tip_ref[1:].T[:, :, None]),
            obstacle_centres=centres,
            obstacle_cov=cov,
            obstacle_radii=radii,
            base_margin=base,
            sigma_max=sigma_max,
            isotropic=iso,
            obstacle_bz32=(-2.0 * centres[..., 2]).astype(np.float32),
            obstacle_norm2=np.einsum('nji,nji->nj', centres, centres),
            start_slack_m=start_slack,
            kernel_refs=np.ascontiguousarray(np.hstack([u_ref[1:], du_ref[1:], tip_ref[1:]])),
        )

    def kernel_params(self, continuous_eq11: bool = False) -> FloatArray:
        """The scalar parameters of :mod:`contiro_planner.kernels` (indices ``P_*`` there)."""
        cfg = self.config
        out = np.zeros(kn.NUM_PARAMS)
        out[kn.P_LENGTH] = self.length_m
        out[kn.P_DT] = self.step_s
        out[kn.P_SPEED_LIMIT] = self.speed_limit_rad_s
        out[kn.P_MAX_BEND] = self.max_bending_rad
        out[kn.P_SPHERE_RADIUS] = self.sphere_radius_m
        out[kn.P_SAFETY] = cfg.safety_distance_m
        out[kn.P_INFLUENCE] = cfg.influence_distance_m
        out[kn.P_Z] = self.z_quantile
        out[kn.P_W_JOINT] = cfg.joint_weight_per_rad2
        out[kn.P_W_RATE] = cfg.joint_rate_weight_s2_per_rad2
        out[kn.P_W_TIP] = cfg.tip_weight_per_m2
        out[kn.P_TERMINAL] = cfg.terminal_factor
        out[kn.P_W_EFFORT] = cfg.effort_weight_s4_per_rad2
        out[kn.P_W_SMOOTH] = cfg.smoothness_weight_s4_per_rad2
        out[kn.P_W_SPEED] = cfg.speed_weight_s2_per_rad2
        out[kn.P_W_CURV] = cfg.curvature_weight_per_rad2
        out[kn.P_W_ACC] = cfg.tip_accel_weight_s4_per_m2
        out[kn.P_ACC_LIMIT] = cfg.tip_accel_limit_m_s2
        out[kn.P_A_O] = cfg.obstacle_weight
        out[kn.P_W_CHANCE] = cfg.chance_weight_per_m2
        out[kn.P_VIOLATION] = cfg.violation_cost
        out[kn.P_SIGMA_EQ11] = SIGMA_EQ11_M2
        out[kn.P_POINTS] = cfg.collision_points
        out[kn.P_CONTINUOUS] = 1.0 if continuous_eq11 else 0.0
        return out

    # ---------------------------------------------------------------- kinematics
    def coefficients(self, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``c_xy``, ``c_z`` (..., P) of the collision points for bending vectors (..., 2).

        Float64 reference form (used off the hot path and by the tests); the point at
        fraction ``f_p`` is ``(c_xy u_x, c_xy u_y, c_z)`` (paper eq. (1)).
        """
        q = np.einsum('...a,...a->...', u, u)
        theta = np.maximum(np.sqrt(q), _THETA_GUARD_RAD)
        half = theta[..., None] * self._half_fractions  # (..., P)
        sh = np.sin(half)
        ch = np.cos(half)
        c_z = (2.0 * self.length_m) * sh * ch / theta[..., None]
        c_xy = (2.0 * self.length_m) * sh * sh / (theta * theta)[..., None]
        return c_xy, c_z

    def workspace(self, steps: int, samples: int, dtype: type = np.float64) -> Workspace:
        """The reusable buffers for (N, K) = (steps, samples) and float ``dtype``."""
        key = (steps, samples, dtype)
        ws = self._workspaces.get(key)
        if ws is None:
            ws = Workspace(steps, samples, dtype)
            self._workspaces[key] = ws
        return ws

    def coefficients32(
        self, u: FloatArray, ws: Workspace | None = None
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Hot-path ``c_xy``, ``c_z`` as float32 (P, N, K) for ``u`` (2, N, K).

        Same formula as :meth:`coefficients`; float32 because numpy's float32 sin/cos are
        SIMD-vectorised (~10x faster than float64 here); the point error is ~1e-7 L. The
        arrays are workspace buffers (valid until its next use).
        """
        n, k = u.shape[1:]
        ws = ws or self.workspace(n, k, u.dtype.type)
        p = self.fractions.size
        plane = (n, k)
        pkn = (p, n, k)
        theta = np.multiply(u[0], u[0], out=ws.buf('k_theta', plane))
        tmp = np.multiply(u[1], u[1], out=ws.buf('k_tmp', plane))
        theta += tmp
        np.sqrt(theta, out=theta)
        np.maximum(theta, _THETA_GUARD_RAD, out=theta)
        same = theta.dtype == np.float32  # float32 batch: no conversion copies
        t32 = theta if same else ws.buf('k_t32', plane, np.float32)
        if not same:
            t32[...] = theta
        half = np.multiply(
            self._half_fractions32[:, None, None], t32, out=ws.buf('k_half', pkn, np.float32)
        )
        sh = np.sin(half, out=ws.buf('c_xy', pkn, np.float32))
        ch = np.cos(half, out=ws.buf('c_z', pkn, np.float32))
        ch *= sh
        sh *= sh
        inv = np.divide(2.0 * self.length_m, theta, out=tmp)
        if same:
            ch *= inv
            inv /= theta
            sh *= inv
            return sh, ch
        t32[...] = inv
        ch *= t32
        inv /= theta
        t32[...] = inv
        sh *= t32
        return sh, ch

    def coefficients_cm(self, u: FloatArray, ws: Workspace) -> tuple[FloatArray, FloatArray]:
        """Float64 ``c_xy``, ``c_z`` (P, N, K) for ``u`` (2, N, K) (:meth:`coefficients`)."""
        c_xy, c_z = self.coefficients(np.moveaxis(u, 0, -1))  # (N, K, P)
        pkn = (c_xy.shape[-1], *c_xy.shape[:-1])
        out_xy = ws.buf('c_xy64', pkn)
        out_z = ws.buf('c_z64', pkn)
        out_xy[...] = np.moveaxis(c_xy, -1, 0)
        out_z[...] = np.moveaxis(c_z, -1, 0)
        return out_xy, out_z

    def tip(self, u: FloatArray) -> FloatArray:
        """Tip positions (..., 3) via :func:`contiro_model.kinematics.tip_position`."""
        return kinematics.tip_position(u, self.length_m)

    # ---------------------------------------------------------------- evaluation
    def evaluate(
        self,
        ctx: ProblemContext,
        u: FloatArray,
        du: FloatArray,
        ddu: FloatArray,
        speed_excess: FloatArray,
        bend_excess: FloatArray,
        *,
        continuous_eq11: bool = False,
        ws: Workspace | None = None,
    ) -> Evaluation:
        """Cost and constraints of trajectories ``u``, ``du``, ``ddu`` (2, N, K)."""
        cfg = self.config
        n, k_samples = u.shape[1:]
        ws = ws or self.workspace(n, k_samples, u.dtype.type)
        plane = (n, k_samples)
        # --- joint tracking (per step, then weighted over the horizon)
        dt = ws.dtype  # cast the small broadcast operands: mixed-dtype ufuncs are slow
        err = np.subtract(
            u, ctx.u_ref_cm.astype(dt, copy=False), out=ws.buf('e_err', (2, n, k_samples))
        )
        err *= err
        step = np.add(err[0], err[1], out=ws.buf('e_step', plane))
        step *= cfg.joint_weight_per_rad2
        np.subtract(du, ctx.du_ref_cm.astype(dt, copy=False), out=err)
        err *= err
        err[0] += err[1]
        err[0] *= cfg.joint_rate_weight_s2_per_rad2
        step += err[0]
        # --- geometry (float32 hot path; float64 batches in float64), tip = last collision point
        c_xy, c_z = (
            self.coefficients32(u, ws) if ws.dtype is np.float32 else self.coefficients_cm(u, ws)
        )
        tip = ws.buf('e_tip', (3, n, k_samples))
        np.multiply(u, c_xy[-1], out=tip[:2])
        tip[2] = c_z[-1]
        tip_err = np.subtract(
            tip, ctx.tip_ref_cm.astype(dt, copy=False), out=ws.buf('e_tip_err', (3, n, k_samples))
        )
        tip_err *= tip_err
        tip_err[0] += tip_err[1]
        tip_err[0] += tip_err[2]
        tip_err[0] *= cfg.tip_weight_per_m2
        step += tip_err[0]
        cost = self.step_weights @ step
        # --- effort and smoothness
        sq = np.multiply(ddu, ddu, out=err)
        sq[0] += sq[1]
        cost += cfg.effort_weight_s4_per_rad2 * sq[0].sum(axis=0)
        diff1, diff2 = _difference_matrices(n, ws.dtype)
        jerk = np.matmul(diff1, ddu, out=err)  # ddu_k - ddu_{k-1}
        jerk[:, 0] -= ctx.prev_ddu.astype(dt)[:, None]
        jerk *= jerk
        jerk[0] += jerk[1]
        cost += cfg.smoothness_weight_s4_per_rad2 * jerk[0].sum(axis=0)
        # --- limits from the rollout
        cost += cfg.speed_weight_s2_per_rad2 * speed_excess
        cost += cfg.curvature_weight_per_rad2 * bend_excess
        # --- tip acceleration by second differences (residual-vibration limit), knots 0..N-1
        acc = np.matmul(diff2, tip, out=tip_err[:, :-1])  # p_{k+1} - 2 p_k + p_{k-1}
        acc[:, 0] += ctx.tip0.astype(dt)[:, None]
        acc *= acc
        acc[0] += acc[1]
        acc[0] += acc[2]
        acc_norm = np.sqrt(acc[0], out=acc[0])
        acc_norm *= 1.0 / (self.step_s**2)
        acc_norm -= cfg.tip_accel_limit_m_s2
        np.maximum(acc_norm, 0.0, out=acc_norm)
        acc_norm *= acc_norm
        cost += cfg.tip_accel_weight_s4_per_m2 * acc_norm.sum(axis=0)
        # --- obstacles
        violations = np.zeros(k_samples, dtype=np.int64)
        min_clear = np.full(k_samples, np.inf)
        min_margin = np.full(k_samples, np.inf)
        if ctx.num_obstacles:
            self._obstacle_terms(
                ctx, u, c_xy, c_z, cost, violations, min_clear, min_margin, continuous_eq11, ws
            )
        return Evaluation(cost, violations, min_clear, min_margin, tip)

    def _obstacle_terms(
        self,
        ctx: ProblemContext,
        u: FloatArray,
        c_xy: NDArray[Any],
        c_z: NDArray[Any],
        cost: FloatArray,
        violations: NDArray[np.int64],
        min_clear: FloatArray,
        min_margin: FloatArray,
        continuous_eq11: bool,
        ws: Workspace,
    ) -> None:
        n, k = u.shape[1:]
        plane = (n, k)
        pkn = c_xy.shape
        gdt = c_xy.dtype.type  # geometry dtype: float32 on the hot path, else float64
        bufs = {
            'd2': ws.buf('o_d2', pkn, gdt),
            'tmp': ws.buf('o_tmp', pkn, gdt),
            'a': ws.buf('o_a', plane),
            'a32': ws.buf('o_a32', plane, gdt),
            'b': ws.buf('o_b', plane),
            'd2_min32': ws.buf('o_d2min32', plane, gdt),
            'clearance': ws.buf('o_clear', plane),
            'slack': ws.buf('o_slack', plane),
            'viol': ws.buf('o_viol', plane),
            'far': ws.buf('o_far', plane, np.bool_),
        }
        bufs['d2_min'] = (
            ws.buf('o_d2min', plane) if ws.dtype is not np.float32 else bufs['d2_min32']
        )
        reach = self._broad_phase(ctx, u, c_xy, c_z) if k > 1 else None
        p_all = c_xy.shape[0]
        for j in range(ctx.num_obstacles):
            steps = slice(0, n)
            points = slice(0, p_all)
            if reach is not None:
                active_steps = np.flatnonzero(np.any(reach[:, :, j], axis=0))
                if active_steps.size == 0:
                    continue  # no sample can come near this obstacle within the horizon
                active_points = np.flatnonzero(np.any(reach[:, :, j], axis=1))
                steps = slice(int(active_steps[0]), int(active_steps[-1]) + 1)
                points = slice(int(active_points[0]), int(active_points[-1]) + 1)
            views = {
                name: arr[points, steps] if arr.ndim == 3 else arr[steps]
                for name, arr in bufs.items()
            }
            self._one_obstacle(
                ctx,
                j,
                steps,
                u[:, steps],
                c_xy[points, steps],
                c_z[points, steps],
                views,
                cost,
                violations,
                min_clear,
                min_margin,
                continuous_eq11,
                ws,
            )

    def _broad_phase(
        self,
        ctx: ProblemContext,
        u: FloatArray,
        c_xy: NDArray[Any],
        c_z: NDArray[Any],
    ) -> BoolArray:
        """(P, N, J) mask: collision sphere p of some sample may reach obstacle j at step n.

        Sample 0 is the reference trajectory of the bound: a backbone point at arc length s
        moves at most ``s |du|`` when the bending vector changes by ``du`` (the Jacobian of
        paper eq. (1) has norm <= s / 2, checked in the tests), so every sample's sphere p is
        at least as far as the nominal's minus ``s_p max_k |u_k - u_0|``.
        """
        diff = u - u[:, :, :1]
        diff *= diff
        spread = np.sqrt(np.max(diff[0] + diff[1], axis=1))  # (N,)
        nominal = np.stack(
            [c_xy[:, :, 0] * u[0, :, 0], c_xy[:, :, 0] * u[1, :, 0], c_z[:, :, 0]], axis=-1
        )  # (P, N, 3)
        rel = nominal[:, :, None, :] - ctx.obstacle_centres[None]  # (P, N, J, 3)
        dist = np.sqrt(np.einsum('pnji,pnji->pnj', rel, rel))  # (P, N, J)
        arc = (self.length_m * self.fractions)[:, None, None]
        lower = dist - arc * spread[None, :, None] - ctx.obstacle_radii - self.sphere_radius_m
        need = np.maximum(
            self.config.influence_distance_m,
            self.config.safety_distance_m + self.z_quantile * ctx.sigma_max,
        )
        reach: BoolArray = lower <= need + 1e-6
        return reach

    def _one_obstacle(
        self,
        ctx: ProblemContext,
        j: int,
        steps: slice,
        u: FloatArray,
        c_xy: NDArray[Any],
        c_z: NDArray[Any],
        bufs: dict[str, NDArray[Any]],
        cost: FloatArray,
        violations: NDArray[np.int64],
        min_clear: FloatArray,
        min_margin: FloatArray,
        continuous_eq11: bool,
        ws: Workspace,
    ) -> None:
        """Chance constraint and eq. (10)-(11) of obstacle ``j`` over the knots ``steps``."""
        cfg = self.config
        d2, tmp, a, a32, b = bufs['d2'], bufs['tmp'], bufs['a'], bufs['a32'], bufs['b']
        d2_min32, d2_min = bufs['d2_min32'], bufs['d2_min']
        clearance, slack, viol, far = bufs['clearance'], bufs['slack'], bufs['viol'], bufs['far']
        d_min = cfg.influence_distance_m
        dt = ws.dtype
        o: NDArray[Any] = ctx.obstacle_centres[steps, j].astype(dt)  # (n, 3)
        # d^2 = c_xy (2L - 2 u.o_xy) - 2 o_z c_z + |o|^2   (|o|^2 added after the min)
        np.multiply(u[0], o[:, 0:1], out=a)
        np.multiply(u[1], o[:, 1:2], out=b)
        a += b
        a *= -2.0
        a += 2.0 * self.length_m
        a32[...] = a
        np.multiply(c_xy, a32, out=d2)
        bz = (
            ctx.obstacle_bz32[steps, j : j + 1]
            if tmp.dtype == np.float32
            else -2.0 * ctx.obstacle_centres[steps, j, 2:3]
        )
        np.multiply(c_z, bz, out=tmp)
        d2 += tmp
        np.min(d2, axis=0, out=d2_min32)  # closest covering sphere (n, K)
        if d2_min is not d2_min32:
            d2_min[...] = d2_min32
        d2_min += ctx.obstacle_norm2[steps, j : j + 1].astype(dt)
        np.maximum(d2_min, 1e-12, out=d2_min)
        np.sqrt(d2_min, out=clearance)
        clearance -= ctx.obstacle_radii[j] + self.sphere_radius_m
        np.subtract(clearance, cfg.safety_distance_m, out=slack)
        if ctx.isotropic[j]:
            slack -= (self.z_quantile * ctx.sigma_max[steps, j : j + 1]).astype(dt)
        else:
            sigma_n = self._line_of_sight_sigma(
                ctx, j, steps, u, c_xy, c_z, d2, d2_min32, d2_min, ws
            )
            sigma_n *= self.z_quantile
            slack -= sigma_n
        sample_clear = clearance.min(axis=0)
        sample_slack = slack.min(axis=0)
        np.minimum(min_clear, sample_clear, out=min_clear)
        np.minimum(min_margin, sample_slack, out=min_margin)
        if sample_slack.min() < 0.0:  # chance-constraint violations (skipped when none)
            np.minimum(slack, 0.0, out=viol)
            n_viol = np.count_nonzero(viol, axis=0)
            viol *= viol
            cost += cfg.chance_weight_per_m2 * viol.sum(axis=0)
            cost += cfg.violation_cost * n_viol
            violations += n_viol
        if sample_clear.min() <= d_min:
            # paper eq. (10)-(11) on the surface clearance d (clipped at 0 inside contact)
            np.greater(clearance, d_min, out=far)
            dc = np.maximum(clearance, 0.0, out=viol)
            dc *= dc
            dc += SIGMA_EQ11_M2
            eq11 = np.divide(cfg.obstacle_weight, dc, out=dc)
            if continuous_eq11:
                eq11 -= cfg.obstacle_weight / (d_min * d_min + SIGMA_EQ11_M2)
            eq11[far] = 0.0
            cost += eq11.sum(axis=0)

    def _line_of_sight_sigma(
        self,
        ctx: ProblemContext,
        j: int,
        steps: slice,
        u: FloatArray,
        c_xy: NDArray[Any],
        c_z: NDArray[Any],
        d2: NDArray[Any],
        d2_min32: NDArray[Any],
        d2_min: FloatArray,
        ws: Workspace,
    ) -> FloatArray:
        """sqrt(n^T Sigma n), n the unit vector from the obstacle to the closest point."""
        closest = np.less_equal(d2, d2_min32)
        # c_xy, c_z >= 0 for |u| <= pi, so the max over the masked points picks the closest
        sel = np.empty_like(d2)
        np.multiply(c_xy, closest, out=sel)
        cxy = sel.max(axis=0).astype(np.float64)
        np.multiply(c_z, closest, out=sel)
        cz = sel.max(axis=0).astype(np.float64)
        o = ctx.obstacle_centres[steps, j, :, None]  # (n, 3, 1)
        rx = u[0] * cxy - o[:, 0]
        ry = u[1] * cxy - o[:, 1]
        rz = cz - o[:, 2]
        s = ctx.obstacle_cov[steps, j, :, :, None]  # (n, 3, 3, 1)
        quad = rx * rx * s[:, 0, 0] + ry * ry * s[:, 1, 1] + rz * rz * s[:, 2, 2]
        quad += 2.0 * (rx * ry * s[:, 0, 1] + rx * rz * s[:, 0, 2] + ry * rz * s[:, 1, 2])
        np.maximum(quad, 0.0, out=quad)
        quad /= d2_min
        sigma: FloatArray = np.sqrt(quad, out=quad)
        return sigma


def build_plan(
    ev: TrajectoryEvaluator,
    name: str,
    ctx: ProblemContext,
    u_traj: FloatArray,
    du_traj: FloatArray,
    ddu_traj: FloatArray,
    evaluation: Evaluation,
    feasible: bool,
    status: str,
    tip_m: FloatArray | None = None,
) -> Plan:
    """Assemble a :class:`Plan` (N+1 knots) from knots 1..N of a single rollout (``tip_m``
    (N+1, 3): the tips when the caller has them, else from ``ev.tip``)."""
    u_full = np.vstack([ctx.u0, u_traj])
    du_full = np.vstack([ctx.du0, du_traj])
    ddu_full = np.vstack([ddu_traj, ddu_traj[-1:]])
    return Plan(
        times_s=ctx.times_s.copy(),
        u=u_full,
        du=du_full,
        ddu=ddu_full,
        tip_m=ev.tip(u_full) if tip_m is None else tip_m,
        cost=float(evaluation.cost[0]),
        min_clearance_m=float(evaluation.min_clearance_m[0]),
        min_margin_m=float(evaluation.min_margin_m[0]),
        feasible=feasible,
        stats=PlanStats(solve_time_s=0.0, status=status),
        planner=name,
    )


def evaluate_controls(
    ev: TrajectoryEvaluator,
    ctx: ProblemContext,
    controls: FloatArray,
    *,
    continuous_eq11: bool = False,
) -> tuple[FloatArray, FloatArray, FloatArray, Evaluation]:
    """Roll out one control sequence (N, 2) and evaluate it: (u, du, ddu_eff, evaluation)."""
    ddu = np.ascontiguousarray(controls.T[:, :, None], dtype=np.float64)
    u, du, eff, speed_ex, bend_ex = rollout(
        ctx.u0, ctx.du0, ddu, ev.step_s, ev.speed_limit_rad_s, ev.max_bending_rad
    )
    result = ev.evaluate(ctx, u, du, eff, speed_ex, bend_ex, continuous_eq11=continuous_eq11)
    result.tip = result.tip.copy()
    return u[:, :, 0].T.copy(), du[:, :, 0].T.copy(), eff[:, :, 0].T.copy(), result


def stopping_plan(ev: TrajectoryEvaluator, name: str, ctx: ProblemContext, status: str) -> Plan:
    """The safe fallback: brake to rest at the joint acceleration limit (``feasible=False``)."""
    controls = stopping_controls(ctx.du0, ev.horizon_steps, ev.step_s, ev.accel_limit_rad_s2)
    u, du, eff, evaluation = evaluate_controls(ev, ctx, controls)
    return build_plan(ev, name, ctx, u, du, eff, evaluation, False, status)


class TabulatedReference:
    """A reference sampled once on a uniform grid and interpolated (cheap ``sample``).

    ``u`` is cubic-Hermite interpolated from the tabulated ``(u, du)``, ``du`` from
    ``(du, ddu)``, ``ddu`` linearly; outside ``[t0, t1]`` the end values are held (with the
    end knot's ``du`` / ``ddu``). With a 10 ms grid on the paper's O path the interpolation
    error is far below a micrometre. Useful when the wrapped reference is expensive to
    evaluate every planning cycle (e.g. one inverse-kinematics solve per knot).
    """

    def __init__(self, reference: ReferenceLike, t0_s: float, t1_s: float, step_s: float) -> None:
        if not (math.isfinite(t0_s) and math.isfinite(t1_s) and t1_s > t0_s):
            raise ValueError('t0_s < t1_s must be finite')
        if not math.isfinite(step_s) or step_s <= 0.0:
            raise ValueError(f'step_s must be finite and > 0, got {step_s!r}')
        count = math.ceil((t1_s - t0_s) / step_s) + 1
        self._t0 = float(t0_s)
        self._h = float(step_s)
        self._count = count
        grid = self._t0 + self._h * np.arange(count)
        u, du, ddu = (np.asarray(a, dtype=np.float64) for a in reference.sample(grid))
        if not all(np.all(np.isfinite(a)) for a in (u, du, ddu)):
            raise ValueError('reference returned non-finite values')
        self._u, self._du, self._ddu = (np.ascontiguousarray(a) for a in (u, du, ddu))

    @property
    def duration_s(self) -> float:
        return self._h * (self._count - 1)

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(u, du, ddu)`` at ``t_s`` (...,), each (..., 2) (compiled: ``kernels.hermite``)."""
        t = np.asarray(t_s, dtype=np.float64)
        flat = np.ascontiguousarray(t.reshape(-1))
        out = np.empty((3, flat.size, 2))
        kn.hermite(flat, self._t0, self._h, self._u, self._du, self._ddu, out)
        shape = (*t.shape, 2)
        return out[0].reshape(shape), out[1].reshape(shape), out[2].reshape(shape)

    def sample_numpy(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`sample` in numpy (the kernel's oracle)."""
        t = np.asarray(t_s, dtype=np.float64)
        x = np.clip((t - self._t0) / self._h, 0.0, self._count - 1.0)
        i = np.minimum(np.floor(x).astype(np.int64), self._count - 2)
        s = (x - i)[..., None]
        h = self._h

        def hermite(p: FloatArray, m: FloatArray) -> FloatArray:
            p0, p1, m0, m1 = p[i], p[i + 1], m[i] * h, m[i + 1] * h
            s2 = s * s
            s3 = s2 * s
            out: FloatArray = (
                (2 * s3 - 3 * s2 + 1) * p0
                + (s3 - 2 * s2 + s) * m0
                + (-2 * s3 + 3 * s2) * p1
                + (s3 - s2) * m1
            )
            return out

        u = hermite(self._u, self._du)
        du = hermite(self._du, self._ddu)
        ddu = (1.0 - s) * self._ddu[i] + s * self._ddu[i + 1]
        return u, du, ddu
