"""STO-MPC: gradient-free stochastic trajectory optimisation in receding horizon (ROS-free).

Paper Sec. 2.2 and 3.2 (1): at every cycle K candidate control sequences are drawn by Gaussian
sampling around the nominal, rolled out over the horizon, scored by a cost with probabilistic
obstacle constraints, and combined by weighted screening into the next nominal; only the first
control is applied. Obstacles move with constant velocity over the horizon (paper eq. (9)); the
obstacle cost is paper eq. (10)-(11); hard constraints become chance constraints with a 95-99 %
confidence (Sec. 2.4); the bending (curvature) limit, the joint speed limit and a tip
acceleration limit (residual vibration) are constraints (clipping in the rollout + penalties).

Formulation (details in docs/planner.md and :mod:`contiro_planner.problem`):

* control: joint acceleration ``ddu`` of the bending vector [rad/s^2], piecewise constant;
  kinematic double-integrator rollout, batched over K samples and N steps ((2, N, K) arrays).
* sampling: ``eps = sigma * clip(F xi, -z_c, z_c)``, ``xi ~ N(0, I)`` (Box-Muller on the
  uniforms of a seeded ``numpy.random.Generator``), ``F`` (N, N) a unit-variance smoothing
  filter across the horizon (AR(1) low-pass, Savitzky-Golay, or identity),
  ``z_c = Phi^-1((1 + 0.95) / 2) = 1.96`` (the paper's 95 % interval);
  ``v = clip(U + eps, +-a_max)`` (joint limits).
* special samples (deterministic, always evaluated): the shifted nominal (``eps = 0``), a
  critically damped reference tracker, a braking sequence, and the RRT seed while it is fresh.
* update (MPPI "weighted screening", Williams et al. 2017): ``w_k = softmax(-(S_k - min S) /
  lambda)``, ``U <- sum_k w_k v_k`` over the *effective* (saturated) controls, optional
  Savitzky-Golay smoothing of ``U``; the control cost ``gamma U^T Sigma^-1 eps`` of MPPI.
* feasibility: if the updated nominal breaks a chance constraint, the best non-violating
  sample is used instead; if every sample violates, an RRT path in configuration space
  (:mod:`contiro_planner.rrt`) seeds a new round of sampling; if that fails too, the plan
  brakes the arm to rest (``feasible=False``).
* warm start: the nominal is shifted by the number of steps elapsed since the last call.
* compiled path (``compiled=True``, the default): sampling after the normal draw, rollouts,
  every cost term and the MPPI update run in the numba kernels of
  :mod:`contiro_planner.kernels` (float64); ``compiled=False`` runs the readable numpy code,
  which the tests use as the oracle. Both draw the same noise from the seeded generator.
* anytime budget: :meth:`StoMpc.set_budget` lowers the sample count / iterations of the next
  solves (see :class:`contiro_planner.anytime.AnytimeBudget`); ``PlanStats`` reports those used.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_model.dynamics import NominalDynamics
from contiro_model.rig import RigParameters, load_rig
from contiro_planner import kernels as kn
from contiro_planner.problem import (
    BoolArray,
    Evaluation,
    FloatArray,
    ObstaclePrediction,
    Plan,
    PlannerConfig,
    PlanStats,
    ProblemContext,
    ReferenceLike,
    TabulatedReference,
    TrajectoryEvaluator,
    build_plan,
    chance_quantile,
    evaluate_controls,
    rollout,
    stopping_controls,
    stopping_plan,
    validate_obstacles,
    validate_state,
)
from contiro_planner.rrt import FreeFn, RrtConfig, rrt_plan

__all__ = ['StoMpc', 'StoMpcConfig', 'noise_filter_matrix', 'savgol_smooth']


class _Hold:
    """A reference holding one bending vector (warm-up input)."""

    def __init__(self, u: FloatArray) -> None:
        self._u = u

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        zero = np.zeros((*np.shape(t_s), 2))
        return zero + self._u, zero.copy(), zero.copy()


_SMOOTHING_KINDS = ('none', 'lowpass', 'savgol')
_BRAKE_INDEX = 2  # sample columns: 0 nominal, 1 reference tracker, 2 brake, 3 RRT seed


@dataclass(frozen=True)
class StoMpcConfig(PlannerConfig):
    """STO-MPC settings on top of the shared :class:`PlannerConfig`."""

    num_samples: int = 1024
    noise_std_rad_s2: float = 3.0  # sigma of the sampled accelerations (both axes)
    noise_clip_confidence: float = 0.95  # samples clipped to this central interval
    temperature: float = 0.5  # lambda of the softmax weights
    control_cost_gamma: float = 0.01  # MPPI control-cost weight
    iterations: int = 1
    noise_smoothing: str = 'lowpass'  # 'none' | 'lowpass' | 'savgol'
    lowpass_correlation: float = 0.7  # AR(1) correlation of consecutive noise steps
    savgol_window: int = 5
    savgol_order: int = 2
    smooth_update: bool = False  # Savitzky-Golay on the updated nominal
    seed: int = 0
    tracking_bandwidth_rad_s: float = 4.0  # omega of the reference-tracking special sample
    rrt_fallback: bool = True
    rrt_lookahead_s: float = 2.0  # how far along the reference a free goal is searched
    rrt_speed_rad_s: float = 0.8  # speed along the RRT path of the seed trajectory
    rrt_max_iterations: int = 1500
    batch_float32: bool = True  # numpy path: sample rollouts in float32 (plan in float64)
    compiled: bool = True  # numba kernels (float64); False: the numpy implementation (oracle)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.num_samples, int) or self.num_samples < 8:
            raise ValueError(f'num_samples must be an integer >= 8, got {self.num_samples!r}')
        if not isinstance(self.iterations, int) or self.iterations < 1:
            raise ValueError(f'iterations must be an integer >= 1, got {self.iterations!r}')
        if self.noise_std_rad_s2 <= 0.0 or self.temperature <= 0.0:
            raise ValueError('noise_std_rad_s2 and temperature must be > 0')
        if not 0.5 < self.noise_clip_confidence < 1.0:
            raise ValueError(
                f'noise_clip_confidence must be in (0.5, 1), got {self.noise_clip_confidence!r}'
            )
        if self.noise_smoothing not in _SMOOTHING_KINDS:
            raise ValueError(
                f'noise_smoothing must be one of {_SMOOTHING_KINDS}, got {self.noise_smoothing!r}'
            )
        if not 0.0 <= self.lowpass_correlation < 1.0:
            raise ValueError(
                f'lowpass_correlation must be in [0, 1), got {self.lowpass_correlation!r}'
            )
        if self.savgol_window < 3 or self.savgol_window % 2 == 0:
            raise ValueError(f'savgol_window must be odd and >= 3, got {self.savgol_window!r}')
        if not 0 <= self.savgol_order < self.savgol_window:
            raise ValueError('savgol_order must be in [0, savgol_window)')
        if self.tracking_bandwidth_rad_s <= 0 or self.rrt_speed_rad_s <= 0:
            raise ValueError('tracking_bandwidth_rad_s and rrt_speed_rad_s must be > 0')


@functools.lru_cache(maxsize=16)
def _hat_matrix(window: int, order: int) -> FloatArray:
    """Least-squares projection (window, window) onto polynomials of degree ``order`` on the
    window's centred sample positions: row i gives the fitted value at sample i.

    Cached (read-only): a QR per plan would call LAPACK every cycle, and a threaded BLAS
    waking its worker threads 20 times a second delayed every other node of the graph
    (encoder sample stamps jittered p50 2.4 ms instead of 0.2 ms in bench_graph)."""
    half = window // 2
    positions = np.arange(window, dtype=np.float64) - half
    q, _ = np.linalg.qr(np.vander(positions, order + 1, increasing=True))
    hat: FloatArray = q @ q.T
    hat.setflags(write=False)
    return hat


def savgol_smooth(x: ArrayLike, window: int, order: int, mode: str) -> FloatArray:
    """Savitzky-Golay smoothing along axis 0 (Savitzky & Golay 1964), as
    ``scipy.signal.savgol_filter(x, window, order, axis=0, mode=mode)`` for ``mode`` in
    ``('nearest', 'interp')``, without importing scipy.signal (~50 MB resident).

    Interior samples: the centre row of the least-squares polynomial fit over the window.
    ``nearest``: the input is padded with its edge values. ``interp``: the first and last
    ``window // 2`` outputs are the fitted polynomial of the first / last full window
    (needs ``window <= len(x)``).
    """
    data = np.asarray(x, dtype=np.float64)
    if mode not in ('nearest', 'interp'):
        raise ValueError(f'mode must be nearest or interp, got {mode!r}')
    if window % 2 == 0 or window < 1 or not 0 <= order < window:
        raise ValueError('window must be odd and positive and order in [0, window)')
    n = data.shape[0]
    half = window // 2
    hat = _hat_matrix(window, order)
    centre = hat[half]
    if mode == 'nearest':
        padded = np.concatenate(
            [np.repeat(data[:1], half, axis=0), data, np.repeat(data[-1:], half, axis=0)]
        )
    else:
        if window > n:
            raise ValueError('mode interp needs window <= len(x)')
        padded = np.concatenate(
            [np.zeros((half, *data.shape[1:])), data, np.zeros((half, *data.shape[1:]))]
        )
    out = np.zeros_like(data)
    for j in range(window):  # correlation with the centre row (symmetric for smoothing)
        out += centre[j] * padded[j : j + n]
    if mode == 'interp':
        out[:half] = np.tensordot(hat[:half], data[:window], axes=1)
        out[n - half :] = np.tensordot(hat[window - half :], data[n - window :], axes=1)
    return out


def noise_filter_matrix(
    kind: str, steps: int, correlation: float, window: int, order: int
) -> FloatArray:
    """Linear filter F (N, N) across the horizon with unit-norm rows (unit-variance output).

    ``lowpass``: stationary AR(1), ``y_k = rho y_{k-1} + sqrt(1 - rho^2) x_k``;
    ``savgol``: Savitzky-Golay smoothing (``mode='interp'``), rows renormalised;
    ``none``: identity.
    """
    if kind == 'none':
        return np.eye(steps)
    if kind == 'lowpass':
        out = np.zeros((steps, steps))
        gain = math.sqrt(1.0 - correlation * correlation)
        for k in range(steps):
            out[k, 0] = correlation**k
            for i in range(1, k + 1):
                out[k, i] = gain * correlation ** (k - i)
        return out
    win = min(window, steps if steps % 2 else steps - 1)
    if win <= order:
        return np.eye(steps)
    mat = savgol_smooth(np.eye(steps), win, order, 'interp')
    mat /= np.linalg.norm(mat, axis=1, keepdims=True)
    return mat


class StoMpc:
    """STO-MPC replanner (see the module docstring). ``plan`` is the entry point."""

    name = 'sto_mpc'

    def __init__(self, config: StoMpcConfig | None = None, rig: RigParameters | None = None):
        self.config = config or StoMpcConfig()
        self.rig = rig if rig is not None else load_rig()
        self.evaluator = TrajectoryEvaluator(self.config, self.rig)
        cfg = self.config
        ev = self.evaluator
        n = ev.horizon_steps
        k = cfg.num_samples
        self._filter = noise_filter_matrix(
            cfg.noise_smoothing, n, cfg.lowpass_correlation, cfg.savgol_window, cfg.savgol_order
        )
        self._clip = chance_quantile(0.5 + 0.5 * cfg.noise_clip_confidence) * cfg.noise_std_rad_s2
        # Component-major buffers (axis, step, sample), flat so that a smaller sample budget
        # K' <= K is a contiguous (2, N, K') view of the same memory (no allocation per call).
        self._xi_flat = np.empty(2 * n * k, dtype=np.float32)
        self._u1 = np.empty(n * k, dtype=np.float32)  # Box-Muller uniforms (2 n k / 2 each)
        self._u2 = np.empty(n * k, dtype=np.float32)
        self._u64 = np.empty(n * k)  # one float64 draw per pair of uniforms
        self._eps_flat = np.empty(2 * n * k, dtype=np.float32)
        # sigma folded into the filter: eps = (sigma F) xi, then clipped at +-z_c sigma
        self._filter32 = (cfg.noise_std_rad_s2 * self._filter).astype(np.float32)
        self._filter64 = cfg.noise_std_rad_s2 * self._filter
        self._dtype: type = np.float32 if cfg.batch_float32 else np.float64
        self._v_flat: NDArray[Any] = np.empty(2 * n * k, dtype=self._dtype)
        # compiled path: float64 candidates and results, one set of flat buffers
        self._kparams = ev.kernel_params()
        self._kflat = {name: np.empty(2 * n * k) for name in ('v', 'u', 'du', 'eff')}
        self._kflat['tip'] = np.empty(3 * n * k)
        self._k1 = {name: np.empty((2, n, 1)) for name in ('v', 'u', 'du', 'eff')}
        self._k1['tip'] = np.empty((3, n, 1))
        self._kvec = {name: np.empty(k) for name in ('speed', 'bend', 'cost', 'clear', 'margin')}
        self._kvec1 = {name: np.empty(1) for name in ('speed', 'bend', 'cost', 'clear', 'margin')}
        points = ev.fractions.size
        self._kscratch = np.empty(kn.scratch_size(points, k))
        self._kscratch1 = np.empty(kn.scratch_size(points, 1))
        self._kweights = np.empty(k)
        self._kviol = np.empty(k, dtype=np.int64)
        self._kviol1 = np.empty(1, dtype=np.int64)
        self._kspan: dict[int, NDArray[np.int64]] = {}
        self._control_gain = cfg.control_cost_gamma / cfg.noise_std_rad_s2**2
        self._samples = k
        self._iterations = cfg.iterations
        self._dynamics = NominalDynamics(self.rig) if cfg.check_torque else None
        self._kmodel = (
            self._dynamics.kernel_model() if self._dynamics is not None else (ev.fractions,) * 3
        )
        self._torque_limit_nm = self.rig.cable_hole_radius_m * self.rig.cable_max_tension_n
        self.reset()

    # ---------------------------------------------------------------- budget
    @property
    def budget(self) -> tuple[int, int]:
        """``(samples, iterations)`` the next ``plan`` calls use."""
        return self._samples, self._iterations

    def set_budget(self, samples: int, iterations: int) -> None:
        """Use ``samples`` (8 <= K' <= num_samples) and ``iterations`` (1 <= I' <= iterations)
        in the next solves (the anytime budget); ``ValueError`` outside those bounds."""
        cfg = self.config
        if not isinstance(samples, int) or not 8 <= samples <= cfg.num_samples:
            raise ValueError(
                f'samples must be an integer in [8, {cfg.num_samples}], got {samples!r}'
            )
        if not isinstance(iterations, int) or not 1 <= iterations <= cfg.iterations:
            raise ValueError(
                f'iterations must be an integer in [1, {cfg.iterations}], got {iterations!r}'
            )
        self._samples = samples
        self._iterations = iterations

    # ---------------------------------------------------------------- live tuning
    #: Config fields :meth:`retune` may change while running: none of them sizes a buffer.
    TUNABLE = (
        'confidence',
        'safety_distance_m',
        'tip_accel_limit_m_s2',
        'joint_speed_limit_rad_s',
        'noise_std_rad_s2',
    )

    def tuned(self, **changes: Any) -> tuple[StoMpcConfig, TrajectoryEvaluator]:
        """The config and evaluator :meth:`retune` would use; ``ValueError`` for a value the
        planner cannot use, ``TypeError`` for a field not in ``TUNABLE``. Changes nothing."""
        unknown = sorted(set(changes) - set(self.TUNABLE))
        if unknown:
            raise TypeError(f'StoMpc cannot retune {", ".join(unknown)} while running')
        config = replace(self.config, **changes)  # __post_init__ checks the values
        evaluator = TrajectoryEvaluator(config, self.rig)
        return config, evaluator

    def retune(self, **changes: Any) -> None:
        """Apply tuning changes (``TUNABLE``; ``joint_speed_limit_rad_s=None``: from the servo
        speed) from the next ``plan`` on. The kernels' parameter vector and the noise arrays
        are refilled in place, so the preallocated sample buffers stay as they are; the warm
        start is kept. Nothing changes when a value is refused (``ValueError``)."""
        config, evaluator = self.tuned(**changes)
        self.config = config
        self.evaluator = evaluator
        self._kparams[:] = evaluator.kernel_params()
        sigma = config.noise_std_rad_s2
        self._clip = chance_quantile(0.5 + 0.5 * config.noise_clip_confidence) * sigma
        np.multiply(self._filter, sigma, out=self._filter64)
        self._filter32[:] = self._filter64
        self._control_gain = config.control_cost_gamma / sigma**2

    # ---------------------------------------------------------------- protocol
    @property
    def horizon_steps(self) -> int:
        return self.evaluator.horizon_steps

    @property
    def step_s(self) -> float:
        return self.evaluator.step_s

    def reset(self) -> None:
        """Forget the warm start and re-seed the generator (same seed -> same plans)."""
        self._rng = np.random.default_rng(self.config.seed)
        self._nominal: FloatArray | None = None
        self._rrt_seed: FloatArray | None = None
        self._rrt_age = 0  # knots the RRT seed has been shifted (dropped after N)
        self._last_t: float | None = None
        self._prev_ddu = np.zeros(2)

    def warm_up(self) -> None:
        """Compile (or load from numba's on-disk cache) the kernels of the plan path, then
        :meth:`reset`. A cold compile takes ~10 s; a node calls this at start so that its
        first solve is not that long."""
        hold = TabulatedReference(_Hold(np.array([0.3, 0.0])), 0.0, 2.0, 0.01)
        still = np.zeros(3)
        obstacles = [  # one isotropic, one anisotropic covariance: both code paths
            ObstaclePrediction(
                np.array([0.2, 0.0, 0.55]), still, 0.02, position_cov_m2=1e-6 * np.eye(3)
            ),
            ObstaclePrediction(
                np.array([0.1, 0.1, 0.5]),
                still,
                0.02,
                position_cov_m2=np.diag([1e-6, 2e-6, 3e-6]),
            ),
        ]
        self.plan(0.0, np.array([0.3, 0.0]), np.zeros(2), hold, obstacles)
        self.reset()

    # ---------------------------------------------------------------- helpers
    def _shift(self, controls: FloatArray, steps: int) -> FloatArray:
        if steps <= 0:
            return controls
        n = controls.shape[0]
        if steps >= n:
            return np.repeat(controls[-1:], n, axis=0)
        return np.concatenate([controls[steps:], np.repeat(controls[-1:], steps, axis=0)])

    def _tracking_controls(self, ctx: ProblemContext) -> FloatArray:
        """Critically damped tracker of the reference: e(t) = (e0 + (de0 + w e0) t) e^{-w t}."""
        n = self.horizon_steps
        dt = self.step_s
        omega = self.config.tracking_bandwidth_rad_s
        e0 = ctx.u0 - ctx.u_ref[0]
        de0 = ctx.du0 - ctx.du_ref[0]
        b = de0 + omega * e0
        tau = (np.arange(n) + 0.5) * dt
        decay = np.exp(-omega * tau)[:, None]
        dde = (omega * omega * (e0 + b * tau[:, None]) - 2.0 * omega * b) * decay
        ff = 0.5 * (ctx.ddu_ref[:-1] + ctx.ddu_ref[1:])
        out: FloatArray = np.clip(
            ff + dde, -self.config.joint_accel_limit_rad_s2, self.config.joint_accel_limit_rad_s2
        )
        return out

    def _standard_normal(self, out: NDArray[np.float32]) -> None:
        """Fill ``out`` (even size) with N(0, 1) by Box-Muller on float32 uniforms.

        Exact Gaussian (up to the 24-bit uniforms, i.e. |z| <= 5.8, far beyond the 1.96 clip),
        3-4x faster here than ``Generator.standard_normal`` since log / sqrt / cos / sin are
        SIMD-vectorised in float32. Both 24-bit uniforms of a pair come from one 53-bit float64
        draw of the seeded generator (half the generator calls of two float32 draws).
        Deterministic for the seed; shared by the compiled and the numpy path.
        """
        flat = out.reshape(-1)
        half = flat.size // 2
        radius, angle = self._u1[:half], self._u2[:half]
        bits = self._u64[:half]
        self._rng.random(out=bits)
        kn.split_uniforms(bits, radius, angle)  # radius in (0, 1], angle in [0, 1)
        np.log(radius, out=radius)
        radius *= np.float32(-2.0)
        np.sqrt(radius, out=radius)
        angle *= np.float32(2.0 * math.pi)
        np.cos(angle, out=flat[:half])
        flat[:half] *= radius
        np.sin(angle, out=flat[half:])
        flat[half:] *= radius

    def _view(self, flat: NDArray[Any], samples: int) -> NDArray[Any]:
        """The contiguous (2, N, K') view of a flat buffer."""
        n = self.horizon_steps
        return flat[: 2 * n * samples].reshape(2, n, samples)

    def _noise(self, samples: int) -> NDArray[np.float32]:
        """Standard-normal draws xi (2, N, K') from the seeded generator (both paths)."""
        xi = self._view(self._xi_flat, samples)
        self._standard_normal(xi)
        return xi

    def _sample(
        self, nominal: FloatArray, specials: Sequence[FloatArray], samples: int
    ) -> NDArray[Any]:
        """Fill and return the candidate controls (2, N, K'), component-major."""
        cfg = self.config
        xi = self._noise(samples)
        eps = self._view(self._eps_flat, samples)
        v = self._view(self._v_flat, samples)
        np.matmul(self._filter32, xi, out=eps)
        np.clip(eps, -self._clip, self._clip, out=eps)
        np.add(eps, nominal.T.astype(self._dtype)[:, :, None], out=v)
        limit = cfg.joint_accel_limit_rad_s2
        np.clip(v, -limit, limit, out=v)
        self._set_specials(v, nominal, specials)
        return v

    @staticmethod
    def _set_specials(v: NDArray[Any], nominal: FloatArray, specials: Sequence[FloatArray]) -> None:
        v[:, :, 0] = nominal.T
        for index, special in enumerate(specials, start=1):
            v[:, :, index] = special.T

    def _span(self, ctx: ProblemContext) -> NDArray[np.int64]:
        """The broad phase's (N, J, 2) scratch for this number of obstacles (kept per J)."""
        j = ctx.num_obstacles
        span = self._kspan.get(j)
        if span is None:
            span = np.empty((self.horizon_steps, j, 2), dtype=np.int64)
            self._kspan[j] = span
        return span

    def _kernel_evaluate(
        self, ctx: ProblemContext, v: FloatArray, bufs: dict[str, FloatArray], single: bool
    ) -> tuple[FloatArray, FloatArray, FloatArray, Evaluation]:
        """Compiled rollout + evaluation of candidates ``v`` (2, N, K'): (u, du, eff, eval)."""
        samples = v.shape[2]
        vec = self._kvec1 if single else self._kvec
        viol = self._kviol1 if single else self._kviol
        if single:
            u, du, eff, tip = bufs['u'], bufs['du'], bufs['eff'], bufs['tip']
        else:
            u, du, eff = (self._view(bufs[name], samples) for name in ('u', 'du', 'eff'))
            tip = bufs['tip'][: 3 * self.horizon_steps * samples].reshape(3, -1, samples)
        cost = vec['cost'][:samples]
        violations = viol[:samples]
        clear = vec['clear'][:samples]
        margin = vec['margin'][:samples]
        kn.rollout_evaluate(
            ctx.u0,
            ctx.du0,
            v,
            self._kparams,
            ctx.kernel_refs,
            ctx.prev_ddu,
            ctx.tip0,
            ctx.obstacle_centres,
            ctx.obstacle_norm2,
            ctx.obstacle_radii,
            ctx.sigma_max,
            ctx.isotropic,
            ctx.obstacle_cov,
            self._span(ctx),
            u,
            du,
            eff,
            vec['speed'][:samples],
            vec['bend'][:samples],
            tip,
            cost,
            violations,
            clear,
            margin,
            self._kscratch1 if single else self._kscratch,
        )
        return u, du, eff, Evaluation(cost, violations, clear, margin, tip)

    def _evaluate_single(
        self, ctx: ProblemContext, controls: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, Evaluation]:
        """One control sequence (N, 2) rolled out and evaluated in float64 (as
        ``evaluate_controls``): (u, du, ddu_eff) (N, 2) each and its evaluation."""
        if not self.config.compiled:
            return evaluate_controls(self.evaluator, ctx, controls)
        v = self._k1['v']
        v[:, :, 0] = controls.T
        u, du, eff, result = self._kernel_evaluate(ctx, v, self._k1, single=True)
        evaluation = Evaluation(
            result.cost.copy(),
            result.violations.copy(),
            result.min_clearance_m.copy(),
            result.min_margin_m.copy(),
            result.tip.copy(),
        )
        return u[:, :, 0].T.copy(), du[:, :, 0].T.copy(), eff[:, :, 0].T.copy(), evaluation

    def _iterate_compiled(
        self, ctx: ProblemContext, nominal: FloatArray, specials: Sequence[FloatArray]
    ) -> tuple[FloatArray, FloatArray, Evaluation, float]:
        """One sampling round in the compiled kernels (same contract as ``_iterate``)."""
        cfg = self.config
        samples = self._samples
        nominal = np.ascontiguousarray(nominal, dtype=np.float64)
        xi = self._noise(samples)
        v = self._view(self._kflat['v'], samples)
        limit = cfg.joint_accel_limit_rad_s2
        if cfg.noise_smoothing == 'lowpass':  # the AR(1) recursion instead of F (N, N)
            sigma, rho = cfg.noise_std_rad_s2, cfg.lowpass_correlation
            kn.sample_candidates_ar1(xi, sigma, rho, self._clip, nominal, limit, v)
        else:
            kn.sample_candidates(xi, self._filter64, self._clip, nominal, limit, v)
        self._set_specials(v, nominal, specials)
        _, _, eff, result = self._kernel_evaluate(ctx, v, self._kflat, single=False)
        updated = np.empty_like(nominal)
        ess = kn.mppi_update(
            result.cost, eff, nominal, self._control_gain, cfg.temperature, updated, self._kweights
        )
        if cfg.smooth_update:
            updated = self._smooth(updated)
        return updated, eff, result, ess

    def _iterate(
        self, ctx: ProblemContext, nominal: FloatArray, specials: Sequence[FloatArray]
    ) -> tuple[FloatArray, FloatArray, Evaluation, float]:
        """One sampling round: returns (updated nominal, effective samples, evaluation, ESS)."""
        cfg = self.config
        if cfg.compiled:
            return self._iterate_compiled(ctx, nominal, specials)
        ev = self.evaluator
        v = self._sample(nominal, specials, self._samples)
        # the batch runs in float32 (halves the memory traffic); the plan is re-evaluated in
        # float64 by evaluate_controls
        ws = ev.workspace(ev.horizon_steps, self._samples, self._dtype)
        u, du, eff, speed_ex, bend_ex = rollout(
            ctx.u0, ctx.du0, v, ev.step_s, ev.speed_limit_rad_s, ev.max_bending_rad, ws
        )
        result = ev.evaluate(ctx, u, du, eff, speed_ex, bend_ex, ws=ws)
        if cfg.control_cost_gamma > 0.0:
            # gamma U^T Sigma^-1 (v - U) summed over the horizon: one GEMV over the samples
            flat_u = nominal.T.reshape(-1)
            ctrl = flat_u.astype(eff.dtype) @ eff.reshape(flat_u.size, -1)
            ctrl -= float(flat_u @ flat_u)
            result.cost += (cfg.control_cost_gamma / cfg.noise_std_rad_s2**2) * ctrl
        cost = result.cost
        weights = np.exp(-(cost - cost.min()) / cfg.temperature)
        weights /= weights.sum()
        updated = np.asarray((eff @ weights.astype(eff.dtype)).T, dtype=np.float64)
        if cfg.smooth_update:
            updated = self._smooth(updated)
        ess = float(1.0 / np.sum(weights * weights))
        return updated, eff, result, ess

    def _smooth(self, controls: FloatArray) -> FloatArray:
        cfg = self.config
        n = controls.shape[0]
        win = min(cfg.savgol_window, n if n % 2 else n - 1)
        if win <= cfg.savgol_order:
            return controls
        return savgol_smooth(controls, win, cfg.savgol_order, 'nearest')

    # ---------------------------------------------------------------- RRT fallback
    def _free_predicate(
        self, ctx: ProblemContext, obstacles: Sequence[ObstaclePrediction], window_s: float
    ) -> FreeFn:
        ev = self.evaluator
        times = ctx.t_s + np.arange(0.0, window_s + 1e-9, 0.5 * ev.step_s)
        centres = []
        needed = []
        for obstacle in obstacles:
            c, cov = obstacle.predict(times)
            sigma = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))
            centres.append(c)
            needed.append(
                obstacle.radius_m
                + ev.sphere_radius_m
                + ev.config.safety_distance_m
                + ev.z_quantile * sigma
                + 0.005  # slack so that the sampler has room around the seed
            )
        o = np.concatenate(centres)  # (T J, 3)
        need = np.concatenate(needed)
        two_l = 2.0 * ev.length_m
        o2 = np.einsum('ti,ti->t', o, o)

        def is_free(configs: FloatArray) -> BoolArray:
            c_xy, c_z = ev.coefficients(configs)  # (M, P)
            a = two_l - 2.0 * configs @ o[:, :2].T  # (M, T)
            d2 = c_xy[:, :, None] * a[:, None, :] - 2.0 * c_z[:, :, None] * o[:, 2] + o2
            d = np.sqrt(np.maximum(d2.min(axis=1), 0.0))  # (M, T)
            free: BoolArray = np.all(d >= need, axis=1)
            return free

        return is_free

    def _rrt_seed_controls(
        self, ctx: ProblemContext, reference: ReferenceLike, obstacles: Sequence[ObstaclePrediction]
    ) -> FloatArray | None:
        cfg = self.config
        ev = self.evaluator
        n = ev.horizon_steps
        window = max(cfg.rrt_lookahead_s, n * ev.step_s)
        is_free = self._free_predicate(ctx, obstacles, n * ev.step_s)
        goal_times = ctx.t_s + np.arange(n * ev.step_s, window + 1e-9, ev.step_s)
        goals, _, _ = reference.sample(goal_times)
        free = is_free(np.asarray(goals))
        if not np.any(free):
            return None
        goal = np.asarray(goals)[int(np.argmax(free))]
        path = rrt_plan(
            ctx.u0,
            goal,
            is_free,
            ev.max_bending_rad,
            self._rng,
            RrtConfig(max_iterations=cfg.rrt_max_iterations),
        )
        if path is None:
            return None
        # waypoints along the path at rrt_speed, tracked by a PD law in the rollout model
        seg = np.hypot(*np.diff(path, axis=0).T)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        s = np.minimum(cfg.rrt_speed_rad_s * ev.step_s * np.arange(1, n + 1), arc[-1])
        way = np.stack([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])], axis=1)
        omega = 2.0 * cfg.tracking_bandwidth_rad_s
        u = ctx.u0.copy()
        du = ctx.du0.copy()
        out = np.empty((n, 2))
        dt = ev.step_s
        limit = cfg.joint_accel_limit_rad_s2
        for k in range(n):
            acc = np.clip(omega * omega * (way[k] - u) - 2.0 * omega * du, -limit, limit)
            out[k] = acc
            du_next = du + acc * dt
            u = u + 0.5 * (du + du_next) * dt
            du = du_next
        return out

    # ---------------------------------------------------------------- plan
    def plan(
        self,
        t_s: float,
        u: ArrayLike,
        du: ArrayLike,
        reference: ReferenceLike,
        obstacles: Sequence[ObstaclePrediction],
    ) -> Plan:
        """Plan from ``(u, du)`` at ``t_s`` around ``reference`` avoiding ``obstacles``.

        Raises ``ValueError`` for non-finite / ill-shaped state or obstacle input. Returns a
        :class:`Plan` with N + 1 knots; ``feasible=False`` marks the braking plan.
        """
        start = time.perf_counter()
        cfg = self.config
        ev = self.evaluator
        n = ev.horizon_steps
        t, u0, du0 = validate_state(t_s, u, du, ev.max_bending_rad, cfg.state_tolerance_rad)
        obstacles = list(obstacles)
        validate_obstacles(obstacles)
        ctx = ev.context(t, u0, du0, self._prev_ddu, reference, obstacles)
        tracking = self._tracking_controls(ctx)
        brake = stopping_controls(du0, n, ev.step_s, cfg.joint_accel_limit_rad_s2)
        if self._nominal is None or self._last_t is None:
            nominal = tracking
        else:
            steps = round((t - self._last_t) / ev.step_s)
            if steps >= n or steps < 0:
                nominal = tracking
                self._rrt_seed = None
            else:
                nominal = self._shift(self._nominal, steps)
                if self._rrt_seed is not None and steps:
                    self._rrt_age += steps
                    self._rrt_seed = (
                        self._shift(self._rrt_seed, steps) if self._rrt_age < n else None
                    )
        specials: list[FloatArray] = [tracking, brake]
        if self._rrt_seed is not None:
            specials.append(self._rrt_seed)
        iterations = 0
        used_fallback = False
        status = 'ok'
        chosen: tuple[FloatArray, FloatArray, FloatArray, Evaluation] | None = None
        result: Evaluation | None = None
        ess = 0.0
        for attempt in range(2):
            for _ in range(self._iterations):
                nominal, eff, result, ess = self._iterate(ctx, nominal, specials)
                iterations += 1
            assert result is not None
            feasible_mask = result.violations == 0
            feasible_mask[_BRAKE_INDEX] = False  # stopping is the last resort, not a plan
            if np.any(feasible_mask):
                single = self._evaluate_single(ctx, nominal)
                if single[3].violations[0] == 0:
                    chosen = single
                else:
                    best = int(np.argmin(np.where(feasible_mask, result.cost, np.inf)))
                    chosen = self._evaluate_single(ctx, eff[:, :, best].T.copy())
                    status = 'best_sample'
                break
            # blocked: every sample except braking breaks a chance constraint
            if attempt == 0 and cfg.rrt_fallback and obstacles and ctx.start_slack_m >= 0.0:
                seed = self._rrt_seed_controls(ctx, reference, obstacles)
                if seed is None:
                    break
                used_fallback = True
                self._rrt_seed = seed
                self._rrt_age = 0
                nominal = seed
                specials = [tracking, brake, seed]
                status = 'rrt_seed'
                continue
            break
        num_violating = int(np.count_nonzero(result.violations)) if result is not None else 0
        feasible = True
        escape = cfg.escape_when_violating and ctx.start_slack_m < 0.0
        if chosen is None and result is not None and escape:
            # every plan violates already at the start: take the least-penalty sample
            best = int(np.argmin(result.cost))
            chosen = self._evaluate_single(ctx, eff[:, :, best].T.copy())
            status = 'escape_start_violates'
            feasible = False
        if chosen is None:
            plan = stopping_plan(ev, self.name, ctx, 'stop_no_feasible_sample')
            self._nominal = None
            self._rrt_seed = None
        else:
            u_traj, du_traj, ddu_traj, evaluation = chosen
            self._nominal = ddu_traj.copy()
            tips = None
            if cfg.compiled:  # the kernel's tips of knots 1..N (paper eq. (1))
                tips = np.vstack([ctx.tip0, evaluation.tip[:, :, 0].T])
            plan = build_plan(
                ev, self.name, ctx, u_traj, du_traj, ddu_traj, evaluation, feasible, status, tips
            )
        self._last_t = t
        self._prev_ddu = plan.ddu[0].copy()
        torque_ok, max_torque = self._torque_check(plan)
        solve_time_s = time.perf_counter() - start
        sample_steps = self._samples * n * max(iterations, 1)
        stats = PlanStats(
            solve_time_s=solve_time_s,
            num_samples=self._samples,
            num_violating_samples=num_violating,
            iterations=iterations,
            effective_sample_size=ess,
            used_fallback=used_fallback,
            status=plan.stats.status,
            ns_per_sample_step=1e9 * solve_time_s / sample_steps,
            max_torque_nm=max_torque,
            torque_ok=torque_ok,
        )
        return Plan(
            times_s=plan.times_s,
            u=plan.u,
            du=plan.du,
            ddu=plan.ddu,
            tip_m=plan.tip_m,
            cost=plan.cost,
            min_clearance_m=plan.min_clearance_m,
            min_margin_m=plan.min_margin_m,
            feasible=plan.feasible,
            stats=stats,
            planner=self.name,
        )

    def _torque_check(self, plan: Plan) -> tuple[bool, float]:
        if self._dynamics is None:
            return True, float('nan')
        if self.config.compiled:
            peak = kn.peak_torque(plan.u[:-1], plan.du[:-1], plan.ddu[:-1], *self._kmodel)
        else:
            tau = self._dynamics.inverse_dynamics(plan.u[:-1], plan.du[:-1], plan.ddu[:-1])
            peak = float(np.max(np.abs(tau)))
        return peak <= self._torque_limit_nm, peak
