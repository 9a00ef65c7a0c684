"""GO-MPC baseline: gradient-based NMPC with hard distance constraints (CasADi / IPOPT).

The paper compares STO-MPC with GO-MPC (Gaussian-observer MPC): the obstacle estimate comes
from a Kalman / Gaussian observer (the perception side's job; here it arrives as an
:class:`~contiro_planner.problem.ObstaclePrediction` with covariance) and the planner is a
gradient-based NMPC whose collision avoidance is a *hard* distance constraint. To compare the
solvers and nothing else, the NLP is built on the same rollout model, horizon, cost weights and
margins as STO-MPC (:mod:`contiro_planner.problem`):

* decision variables: the accelerations ``ddu`` (N, 2), bounded by the joint acceleration limit;
  ``du = du0 + S ddu`` and ``u = u0 + (dt/2) du0 + G du`` (the same double integrator);
* cost: the same tracking, effort, smoothness and tip-acceleration terms, paper eq. (10)-(11)
  made continuous and smooth (``softplus(A/(d^2 + 0.06) - A/(d_min^2 + 0.06))`` per collision
  sphere, width 1 % of ``A/0.06``): with the plain switch IPOPT stalls at ``d = d_min``;
* constraints: ``|p_kp - o_kj|^2 >= (r_o + R_sphere + d_safe + z sigma_max)^2`` for every knot,
  covering sphere and obstacle (the Gaussian margin as a deterministic hard constraint), joint
  speed limit (linear), bending limit ``|u_k|^2 <= theta_max^2``.

The NLP is built once (``nlpsol`` with parameters, at most ``max_obstacles`` obstacles; unused
slots are parked far away) and re-solved each cycle, warm-started with the shifted previous
primal and dual solution. Solvers (``solver``), as a practitioner would run them in real time:

* ``'ipopt'``: interior point to ``tolerance`` (at most ``max_iterations``);
  ``ipopt_warm_options`` adds the warm-start settings IPOPT needs to profit from a warm start
  (small bound pushes and a small initial barrier, so the shifted solution is not pushed back
  into the interior);
* ``'sqp_rti'``: CasADi's ``sqpmethod`` with qpOASES and at most ``sqp_iterations`` SQP steps
  per cycle (1 = the real-time iteration: one QP per cycle from the shifted previous solution),
  exact Hessian regularised to a convex QP (``eigen-clip`` breaks ``Function.stats`` in
  CasADi 3.8.2). Its iterate is used when it passes the same
  feasibility check as IPOPT's (margins of the evaluated trajectory), converged or not.

The constant-curvature shape functions are even power series
(degree ``_SERIES_TERMS``) in ``x = f^2 |u|^2`` so that the expressions are smooth at u = 0.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from contiro_model.rig import RigParameters, load_rig
from contiro_planner.problem import (
    NLP_SOLVERS,
    SIGMA_EQ11_M2,
    FloatArray,
    ObstaclePrediction,
    Plan,
    PlannerConfig,
    PlanStats,
    ProblemContext,
    ReferenceLike,
    TrajectoryEvaluator,
    _integration_matrices,
    build_plan,
    evaluate_controls,
    stopping_plan,
    validate_obstacles,
    validate_state,
)

__all__ = ['NLP_SOLVERS', 'CasadiMpc', 'GoMpc', 'GoMpcConfig']

_SERIES_TERMS = 12
_PARKED_M = 100.0  # where unused obstacle slots sit
_SOFTPLUS_FRACTION = 0.01  # smoothing width of eq. (11)'s switch, relative to A_o / sigma


@dataclass(frozen=True)
class GoMpcConfig(PlannerConfig):
    """GO-MPC settings on top of the shared :class:`PlannerConfig`."""

    max_obstacles: int = 4
    max_iterations: int = 100
    tolerance: float = 1e-6
    acceptable_tolerance: float = 1e-4
    constraint_tolerance_m: float = 1e-4  # accepted violation when checking the solution
    solver: str = 'ipopt'  # 'ipopt' | 'sqp_rti'
    ipopt_warm_options: bool = False
    sqp_iterations: int = 1  # SQP steps per cycle of 'sqp_rti'

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.solver not in NLP_SOLVERS:
            raise ValueError(f'solver must be one of {NLP_SOLVERS}, got {self.solver!r}')
        if not isinstance(self.sqp_iterations, int) or self.sqp_iterations < 1:
            raise ValueError(f'sqp_iterations must be an integer >= 1, got {self.sqp_iterations!r}')
        if not isinstance(self.max_obstacles, int) or self.max_obstacles < 1:
            raise ValueError(f'max_obstacles must be an integer >= 1, got {self.max_obstacles!r}')
        if not isinstance(self.max_iterations, int) or self.max_iterations < 1:
            raise ValueError(f'max_iterations must be an integer >= 1, got {self.max_iterations!r}')


def _solver_plugin(cfg: GoMpcConfig) -> str:
    return 'ipopt' if cfg.solver == 'ipopt' else 'sqpmethod'


def _solver_options(cfg: GoMpcConfig) -> dict[str, Any]:
    """``nlpsol`` options of the configured solver (see the module docstring)."""
    if cfg.solver == 'sqp_rti':
        return {
            'qpsol': 'qpoases',
            'qpsol_options': {'printLevel': 'none', 'error_on_fail': False},
            'max_iter': cfg.sqp_iterations,
            'convexify_strategy': 'regularize',
            'print_header': False,
            'print_iteration': False,
            'print_status': False,
            'print_time': False,
            'error_on_fail': False,
        }
    options: dict[str, Any] = {
        'ipopt.print_level': 0,
        'print_time': False,
        'ipopt.sb': 'yes',
        'ipopt.max_iter': cfg.max_iterations,
        'ipopt.tol': cfg.tolerance,
        'ipopt.acceptable_tol': cfg.acceptable_tolerance,
        'ipopt.warm_start_init_point': 'yes',
        'ipopt.mu_strategy': 'adaptive',
    }
    if cfg.ipopt_warm_options:
        options.update(
            {
                'ipopt.warm_start_bound_push': 1e-6,
                'ipopt.warm_start_bound_frac': 1e-6,
                'ipopt.warm_start_slack_bound_push': 1e-6,
                'ipopt.warm_start_slack_bound_frac': 1e-6,
                'ipopt.warm_start_mult_bound_push': 1e-6,
                'ipopt.mu_init': 1e-4,
            }
        )
    return options


def _series(offset: int) -> list[float]:
    return [(-1.0) ** n / math.factorial(2 * n + offset) for n in range(_SERIES_TERMS)]


_C_SERIES = _series(2)  # C(x) = (1 - cos sqrt x) / x
_S_SERIES = _series(1)  # S(x) = sin(sqrt x) / sqrt x


def _horner(coefficients: list[float], x: Any) -> Any:
    out = coefficients[-1]
    for c in coefficients[-2::-1]:
        out = out * x + c
    return out


class CasadiMpc:
    """Shared NLP builder of GO-MPC and APF-MPC; ``obstacle_mode`` selects the obstacle terms.

    ``'chance'``: hard constraint with the Gaussian margin plus continuous eq. (10)-(11) cost
    (GO-MPC). ``'apf'``: artificial potential field cost and a hard constraint without the
    uncertainty margin (APF-MPC, :mod:`contiro_planner.apf_mpc`).
    """

    name = 'casadi_mpc'
    obstacle_mode = 'chance'

    def __init__(self, config: GoMpcConfig | None = None, rig: RigParameters | None = None):
        self.config = config or GoMpcConfig()
        self.rig = rig if rig is not None else load_rig()
        self.evaluator = TrajectoryEvaluator(self.config, self.rig)
        self._build()
        self.reset()

    @property
    def horizon_steps(self) -> int:
        return self.evaluator.horizon_steps

    @property
    def step_s(self) -> float:
        return self.evaluator.step_s

    def reset(self) -> None:
        """Forget the warm start."""
        self._x0: FloatArray | None = None
        self._lam_g: FloatArray | None = None
        self._lam_x: FloatArray | None = None
        self._last_t: float | None = None
        self._prev_ddu = np.zeros(2)

    # ---------------------------------------------------------------- obstacle terms
    def _obstacle_cost(self, clearance: Any, active: Any) -> Any:
        """Continuous paper eq. (10)-(11) per collision sphere (GO-MPC)."""
        cfg = self.config
        d_min = cfg.influence_distance_m
        a_o = cfg.obstacle_weight
        dc = ca.fmax(clearance, 0.0)
        term = a_o / (dc * dc + SIGMA_EQ11_M2) - a_o / (d_min * d_min + SIGMA_EQ11_M2)
        # softplus instead of max(0, .): IPOPT stalls on the kink at d = d_min
        eps = _SOFTPLUS_FRACTION * a_o / SIGMA_EQ11_M2
        return active * eps * ca.log1p(ca.exp(term / eps))

    def _required_distance(self, ctx: ProblemContext) -> FloatArray:
        """Centre distance (N, J) required: r_o + R_sphere + d_safe + z sigma_max."""
        ev = self.evaluator
        out: FloatArray = ctx.base_margin[None, :] + ev.z_quantile * ctx.sigma_max
        return out

    # ---------------------------------------------------------------- NLP
    def _build(self) -> None:
        cfg = self.config
        ev = self.evaluator
        n = ev.horizon_steps
        jmax = cfg.max_obstacles
        dt = ev.step_s
        length = ev.length_m
        fractions = ev.fractions
        speed_mat, trap_mat = _integration_matrices(n, float(dt))

        v = ca.SX.sym('ddu', n, 2)
        p_u0 = ca.SX.sym('u0', 1, 2)
        p_du0 = ca.SX.sym('du0', 1, 2)
        p_prev = ca.SX.sym('prev', 1, 2)
        p_uref = ca.SX.sym('u_ref', n, 2)
        p_duref = ca.SX.sym('du_ref', n, 2)
        p_tipref = ca.SX.sym('tip_ref', n, 3)
        p_tip0 = ca.SX.sym('tip0', 1, 3)
        p_obs = ca.SX.sym('obs', n, 3 * jmax)
        p_req = ca.SX.sym('req', n, jmax)
        p_rad = ca.SX.sym('rad', 1, jmax)
        p_act = ca.SX.sym('act', 1, jmax)
        params = [
            p_u0,
            p_du0,
            p_prev,
            p_uref,
            p_duref,
            p_tipref,
            p_tip0,
            p_obs,
            p_req,
            p_rad,
            p_act,
        ]
        self._param_shapes = [(int(s.size1()), int(s.size2())) for s in params]

        ones = np.ones((n, 1))
        du = ca.mtimes(ca.DM(speed_mat), v) + ca.mtimes(ca.DM(ones), p_du0)
        u = ca.mtimes(ca.DM(trap_mat), du) + ca.mtimes(ca.DM(ones), p_u0 + 0.5 * dt * p_du0)
        q = u[:, 0] ** 2 + u[:, 1] ** 2  # (N, 1)

        weights = ev.step_weights
        cost: Any = 0
        g: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []
        tips = []
        for k in range(n):
            cost_k = cfg.joint_weight_per_rad2 * ca.sumsqr(u[k, :] - p_uref[k, :])
            cost_k += cfg.joint_rate_weight_s2_per_rad2 * ca.sumsqr(du[k, :] - p_duref[k, :])
            points = []
            for f in fractions:
                x = f * f * q[k]
                c_xy = length * f * f * _horner(_C_SERIES, x)
                c_z = length * f * _horner(_S_SERIES, x)
                points.append(ca.horzcat(c_xy * u[k, 0], c_xy * u[k, 1], c_z))
            tip = points[-1]
            tips.append(tip)
            cost_k += cfg.tip_weight_per_m2 * ca.sumsqr(tip - p_tipref[k, :])
            cost_k += self._extra_tip_cost(tip, p_tipref[k, :])
            for j in range(jmax):
                o = p_obs[k, 3 * j : 3 * j + 3]
                for point in points:
                    d2 = ca.sumsqr(point - o)
                    g.append(d2 - p_req[k, j] ** 2)
                    lbg.append(0.0)
                    ubg.append(math.inf)
                    clearance = ca.sqrt(d2 + 1e-12) - p_rad[0, j] - ev.sphere_radius_m
                    cost_k += self._obstacle_cost(clearance, p_act[0, j])
            cost += float(weights[k]) * cost_k
            # bending limit and joint speed limit
            g.append(q[k])
            lbg.append(-math.inf)
            ubg.append(ev.max_bending_rad**2)
            for a in range(2):
                g.append(du[k, a])
                lbg.append(-ev.speed_limit_rad_s)
                ubg.append(ev.speed_limit_rad_s)
        # effort, smoothness, tip acceleration hinge (same as the sampling evaluator)
        cost += cfg.effort_weight_s4_per_rad2 * ca.sumsqr(v)
        cost += cfg.smoothness_weight_s4_per_rad2 * (
            ca.sumsqr(v[0, :] - p_prev) + ca.sumsqr(v[1:, :] - v[:-1, :])
        )
        all_tips = [p_tip0, *tips]
        for k in range(n - 1):
            acc = (all_tips[k + 2] - 2 * all_tips[k + 1] + all_tips[k]) / dt**2
            excess = ca.fmax(ca.sqrt(ca.sumsqr(acc) + 1e-12) - cfg.tip_accel_limit_m_s2, 0.0)
            cost += cfg.tip_accel_weight_s4_per_m2 * excess**2
        p_all = ca.vertcat(*[ca.vec(s) for s in params])
        nlp = {'x': ca.vec(v), 'p': p_all, 'f': cost, 'g': ca.vertcat(*g)}
        self._solver = ca.nlpsol(f'{self.name}_nlp', _solver_plugin(cfg), nlp, _solver_options(cfg))
        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        limit = cfg.joint_accel_limit_rad_s2
        self._lbx = np.full(2 * n, -limit)
        self._ubx = np.full(2 * n, limit)

    def _extra_tip_cost(self, tip: Any, tip_ref: Any) -> Any:
        return 0

    def _parameters(self, ctx: ProblemContext) -> FloatArray:
        cfg = self.config
        n = self.horizon_steps
        jmax = cfg.max_obstacles
        j = ctx.num_obstacles
        if j > jmax:
            raise ValueError(f'{j} obstacles exceed max_obstacles = {jmax}')
        obs = np.full((n, jmax, 3), _PARKED_M)
        obs[:, :j] = ctx.obstacle_centres
        req = np.zeros((n, jmax))
        req[:, :j] = self._required_distance(ctx)
        rad = np.zeros((1, jmax))
        rad[0, :j] = ctx.obstacle_radii
        act = np.zeros((1, jmax))
        act[0, :j] = 1.0
        values = [
            ctx.u0[None],
            ctx.du0[None],
            ctx.prev_ddu[None],
            ctx.u_ref[1:],
            ctx.du_ref[1:],
            ctx.tip_ref[1:],
            ctx.tip0[None],
            obs.reshape(n, 3 * jmax),
            req,
            rad,
            act,
        ]
        # casadi vec() is column-major
        return np.concatenate([np.asarray(val, dtype=np.float64).T.reshape(-1) for val in values])

    def _warm_start(self, t: float) -> FloatArray | None:
        if self._x0 is None or self._last_t is None:
            return None
        n = self.horizon_steps
        steps = round((t - self._last_t) / self.step_s)
        if steps < 0 or steps >= n:
            return None
        controls = self._x0.reshape(2, n).T
        shifted = np.concatenate([controls[steps:], np.repeat(controls[-1:], steps, axis=0)])
        out: FloatArray = shifted.T.reshape(-1)
        return out

    def _feasible(self, ctx: ProblemContext, min_margin_m: float, min_clear_m: float) -> bool:
        return min_margin_m >= -self.config.constraint_tolerance_m

    # ---------------------------------------------------------------- plan
    def plan(
        self,
        t_s: float,
        u: ArrayLike,
        du: ArrayLike,
        reference: ReferenceLike,
        obstacles: Sequence[ObstaclePrediction],
    ) -> Plan:
        """Solve the NLP from ``(u, du)`` at ``t_s`` (ValueError on non-finite input)."""
        start = time.perf_counter()
        cfg = self.config
        ev = self.evaluator
        n = ev.horizon_steps
        t, u0, du0 = validate_state(t_s, u, du, ev.max_bending_rad, cfg.state_tolerance_rad)
        obstacles = list(obstacles)
        validate_obstacles(obstacles)
        ctx = ev.context(t, u0, du0, self._prev_ddu, reference, obstacles)
        params = self._parameters(ctx)
        x0 = self._warm_start(t)
        args: dict[str, Any] = {
            'p': params,
            'lbx': self._lbx,
            'ubx': self._ubx,
            'lbg': self._lbg,
            'ubg': self._ubg,
        }
        if x0 is None:
            x0 = np.zeros(2 * n)
            # the reference feed-forward as the cold start
            x0[:n] = 0.5 * (ctx.ddu_ref[:-1, 0] + ctx.ddu_ref[1:, 0])
            x0[n:] = 0.5 * (ctx.ddu_ref[:-1, 1] + ctx.ddu_ref[1:, 1])
            x0 = np.clip(x0, self._lbx, self._ubx)
        else:
            if self._lam_g is not None:
                args['lam_g0'] = self._lam_g
            if self._lam_x is not None:
                args['lam_x0'] = self._lam_x
        args['x0'] = x0
        solution = self._solver(**args)
        stats = self._solver.stats()
        status = str(stats.get('return_status', ''))
        success = bool(stats.get('success', False)) or status == 'Solved_To_Acceptable_Level'
        x = np.asarray(solution['x'], dtype=np.float64).reshape(-1)
        if cfg.solver == 'sqp_rti':
            # a real-time iteration stops before convergence by design: its iterate counts when
            # it is finite and passes the feasibility check below
            success = bool(np.all(np.isfinite(x)))
        controls = x.reshape(2, n).T
        u_traj, du_traj, ddu_traj, evaluation = evaluate_controls(
            ev, ctx, controls, continuous_eq11=True
        )
        ok = success and self._feasible(
            ctx, float(evaluation.min_margin_m[0]), float(evaluation.min_clearance_m[0])
        )
        if ok:
            self._x0 = x
            self._lam_g = np.asarray(solution['lam_g'], dtype=np.float64).reshape(-1)
            self._lam_x = np.asarray(solution['lam_x'], dtype=np.float64).reshape(-1)
            plan = build_plan(
                ev, self.name, ctx, u_traj, du_traj, ddu_traj, evaluation, True, status
            )
        else:
            self.reset()
            plan = stopping_plan(ev, self.name, ctx, f'stop_{status or "solver_failed"}')
        self._last_t = t
        self._prev_ddu = plan.ddu[0].copy()
        solve_time_s = time.perf_counter() - start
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
            stats=PlanStats(
                solve_time_s=solve_time_s,
                iterations=int(stats.get('iter_count', 0)),
                status=plan.stats.status,
            ),
            planner=self.name,
        )


class GoMpc(CasadiMpc):
    """GO-MPC: NMPC with the Gaussian obstacle margin as a hard constraint (IPOPT)."""

    name = 'go_mpc'
    obstacle_mode = 'chance'
