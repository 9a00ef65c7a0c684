"""The compiled STO-MPC kernels against the numpy implementation (the oracle).

Tolerances: the kernels and the float64 numpy path compute the same float64 formulas in a
different order (running sums instead of GEMMs, an angle-addition recurrence and a Taylor
series instead of libm sin / cos), so rollouts agree to 1e-12 rad and costs to a relative
1e-9; the numpy candidates are built in float32 (its filter GEMM), so candidates agree to
1e-5 rad/s^2; the MPPI warm start carries those differences from cycle to cycle, so whole
receding-horizon runs agree to 1e-5 rad.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_model import kinematics
from contiro_model.dynamics import NominalDynamics
from contiro_model.rig import RigParameters
from contiro_planner import kernels as kn
from contiro_planner.problem import (
    ObstaclePrediction,
    PlannerConfig,
    ProblemContext,
    TabulatedReference,
    TrajectoryEvaluator,
    rollout,
)
from contiro_planner.sto_mpc import StoMpc, StoMpcConfig

N = 12


class _Hold:
    """A reference holding ``u`` (its tip is the tracking target)."""

    def __init__(self, u: np.ndarray) -> None:
        self.u = np.asarray(u, dtype=np.float64)

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z = np.zeros((*np.shape(t), 2))
        return z + self.u, z.copy(), z.copy()


def _obstacles(rng: np.random.Generator, u0: np.ndarray, count: int) -> list[ObstaclePrediction]:
    """Obstacles near the arm (some touching it), isotropic and anisotropic, some moving."""
    out = []
    for i in range(count):
        near = kinematics.tip_position(u0 + rng.normal(0.0, 0.15, 2), 0.6)
        near = near * rng.uniform(0.6, 1.0)  # anywhere along the backbone
        if i % 2:
            cov = np.eye(3) * rng.uniform(1e-7, 4e-4)
        else:
            a = rng.normal(0.0, 0.01, (3, 3))
            cov = a @ a.T
        out.append(
            ObstaclePrediction(
                near + rng.normal(0.0, 0.03, 3),
                rng.normal(0.0, 0.2, 3),
                rng.uniform(0.01, 0.04),
                stamp_s=0.0,
                position_cov_m2=cov,
                velocity_cov_m2_s2=np.eye(3) * rng.uniform(0.0, 1e-3),
            )
        )
    return out


def _context(
    ev: TrajectoryEvaluator, rng: np.random.Generator, u0: np.ndarray, count: int
) -> ProblemContext:
    du0 = rng.normal(0.0, 0.3, 2)
    target = u0 + rng.normal(0.0, 0.1, 2)
    return ev.context(
        0.0, u0, du0, rng.normal(0.0, 2.0, 2), _Hold(target), _obstacles(rng, u0, count)
    )


def _kernel_eval(
    ev: TrajectoryEvaluator, ctx: ProblemContext, ddu: np.ndarray, continuous: bool = False
) -> dict[str, np.ndarray]:
    n, k = ddu.shape[1:]
    out = {name: np.empty((2, n, k)) for name in ('u', 'du', 'eff')}
    out['tip'] = np.empty((3, n, k))
    for name in ('speed', 'bend', 'cost', 'clear', 'margin'):
        out[name] = np.empty(k)
    out['viol'] = np.empty(k, dtype=np.int64)
    span = np.empty((n, ctx.num_obstacles, 2), dtype=np.int64)
    kn.rollout_evaluate(
        ctx.u0,
        ctx.du0,
        np.ascontiguousarray(ddu),
        ev.kernel_params(continuous),
        ctx.kernel_refs,
        ctx.prev_ddu,
        ctx.tip0,
        ctx.obstacle_centres,
        ctx.obstacle_norm2,
        ctx.obstacle_radii,
        ctx.sigma_max,
        ctx.isotropic,
        ctx.obstacle_cov,
        span,
        out['u'],
        out['du'],
        out['eff'],
        out['speed'],
        out['bend'],
        out['tip'],
        out['cost'],
        out['viol'],
        out['clear'],
        out['margin'],
        np.empty(kn.scratch_size(ev.fractions.size, k)),
    )
    return out


def _check_batch(
    ev: TrajectoryEvaluator, ctx: ProblemContext, ddu: np.ndarray, continuous: bool = False
) -> dict[str, np.ndarray]:
    """Kernel vs numpy (float64) on one batch: rollouts, tips, costs, constraints."""
    n, k = ddu.shape[1:]
    ws = ev.workspace(n, k, np.float64)
    u, du, eff, sx, bx = rollout(
        ctx.u0, ctx.du0, ddu, ev.step_s, ev.speed_limit_rad_s, ev.max_bending_rad, ws
    )
    ref = ev.evaluate(ctx, u, du, eff, sx, bx, continuous_eq11=continuous, ws=ws)
    got = _kernel_eval(ev, ctx, ddu, continuous)
    np.testing.assert_allclose(got['u'], u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got['du'], du, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got['eff'], eff, rtol=0, atol=1e-9)  # (du_k - du_k-1) / dt
    np.testing.assert_allclose(got['speed'], sx, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got['bend'], bx, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got['tip'], ref.tip, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got['cost'], ref.cost, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(got['viol'], ref.violations)
    # The numpy broad phase evaluates a superset of the kernel's pairs (contiguous ranges), and
    # both skip only what is provably beyond the influence distance: equal wherever it counts.
    near = ref.min_clearance_m <= ev.config.influence_distance_m
    np.testing.assert_allclose(got['clear'][near], ref.min_clearance_m[near], atol=1e-12)
    if k == 1:  # no broad phase: everything is evaluated on both sides
        np.testing.assert_allclose(got['clear'], ref.min_clearance_m, atol=1e-12)
        np.testing.assert_allclose(got['margin'], ref.min_margin_m, atol=1e-12)
    # the separate kernels (rollout, then evaluation of every pair) agree with the combined one
    points = ev.fractions.size
    scratch = np.empty(kn.scratch_size(points, k))
    sep = {name: np.empty_like(got[name]) for name in got}
    kn.rollout_batch(
        ctx.u0,
        ctx.du0,
        np.ascontiguousarray(ddu),
        ev.kernel_params(continuous),
        sep['u'],
        sep['du'],
        sep['eff'],
        sep['speed'],
        sep['bend'],
        scratch,
    )
    span = np.zeros((n, ctx.num_obstacles, 2), dtype=np.int64)
    span[:, :, 1] = points - 1
    kn.evaluate_batch(
        sep['u'],
        sep['du'],
        sep['eff'],
        sep['speed'],
        sep['bend'],
        ev.kernel_params(continuous),
        ctx.kernel_refs,
        ctx.prev_ddu,
        ctx.tip0,
        ctx.obstacle_centres,
        ctx.obstacle_norm2,
        ctx.obstacle_radii,
        ctx.sigma_max,
        ctx.isotropic,
        ctx.obstacle_cov,
        span,
        sep['tip'],
        sep['cost'],
        sep['viol'],
        sep['clear'],
        sep['margin'],
        scratch,
    )
    for name in ('u', 'du', 'eff', 'tip', 'cost', 'viol'):
        np.testing.assert_array_equal(sep[name], got[name])
    if k == 1:
        np.testing.assert_array_equal(sep['clear'], got['clear'])
    return got


@given(
    seed=st.integers(0, 2**32 - 1),
    ux=st.floats(-1.2, 1.2),
    uy=st.floats(-1.2, 1.2),
    sigma=st.floats(0.1, 30.0),
    count=st.integers(0, 4),
    continuous=st.booleans(),
    samples=st.sampled_from([16, 300]),
)
@settings(max_examples=60, deadline=None)
def test_rollout_and_cost_match_numpy(
    rig: RigParameters,
    seed: int,
    ux: float,
    uy: float,
    sigma: float,
    count: int,
    continuous: bool,
    samples: int,
) -> None:
    ev = TrajectoryEvaluator(PlannerConfig(horizon_steps=N, joint_speed_limit_rad_s=1.0), rig)
    rng = np.random.default_rng(seed)
    u0 = np.array([ux, uy])
    if math.hypot(ux, uy) > ev.max_bending_rad:
        u0 *= 0.99 * ev.max_bending_rad / math.hypot(ux, uy)
    ctx = _context(ev, rng, u0, count)
    ddu = rng.normal(0.0, sigma, (2, N, samples))
    ddu[:, :, 0] = 0.0  # the broad phase's reference
    _check_batch(ev, ctx, ddu, continuous)
    _check_batch(ev, ctx, ddu[:, :, 3:4].copy(), continuous)  # K = 1: no broad phase


def test_edge_cases_match_numpy(rig: RigParameters) -> None:
    """theta -> 0, the bending projection, speed saturation, contact, the libm fallback."""
    rng = np.random.default_rng(3)
    # straight arm at rest, zero controls: theta = 0 at every knot
    ev = TrajectoryEvaluator(PlannerConfig(horizon_steps=N), rig)
    tip = kinematics.tip_position(np.zeros(2), rig.arm_length_m)
    touching = ObstaclePrediction(
        tip + np.array([0.03, 0.0, 0.0]), [0, 0, 0], 0.02
    )  # inside the sphere
    ctx = ev.context(0.0, np.zeros(2), np.zeros(2), np.zeros(2), _Hold(np.zeros(2)), [touching])
    got = _check_batch(ev, ctx, np.zeros((2, N, 1)))
    assert got['viol'][0] == N and got['clear'][0] < 0.0
    # pushed hard outward at the bending limit with a tight speed limit
    cfg = PlannerConfig(horizon_steps=N, max_bending_rad=0.8, joint_speed_limit_rad_s=0.5)
    ev = TrajectoryEvaluator(cfg, rig)
    ctx = _context(ev, rng, np.array([0.78, 0.0]), 2)
    ddu = rng.normal(20.0, 5.0, (2, N, 8))
    got = _check_batch(ev, ctx, ddu)
    assert np.all(got['bend'] > 0.0) and np.all(got['speed'] > 0.0)
    # one covering sphere and large bending: phi = theta / 4 > 0.4, the libm branch
    ev = TrajectoryEvaluator(
        PlannerConfig(horizon_steps=N, collision_points=1, max_bending_rad=2.5), rig
    )
    ctx = _context(ev, rng, np.array([2.0, 0.9]), 3)
    _check_batch(ev, ctx, rng.normal(0.0, 3.0, (2, N, 8)))


def test_sampling_matches_numpy(rig: RigParameters) -> None:
    """Low-pass filter, noise clip and acceleration clip (paper Sec. 2.2 (1)) on the same xi."""
    numpy_path = StoMpc(
        StoMpcConfig(horizon_steps=N, num_samples=64, compiled=False, batch_float32=False), rig
    )
    compiled = StoMpc(StoMpcConfig(horizon_steps=N, num_samples=64), rig)
    nominal = np.random.default_rng(1).normal(0.0, 6.0, (N, 2))  # some beyond a_max
    expected = numpy_path._sample(nominal, [], 64).copy()
    numpy_path.reset()
    xi = numpy_path._noise(64)
    got = np.empty((2, N, 64))
    limit = compiled.config.joint_accel_limit_rad_s2
    kn.sample_candidates(xi, compiled._filter64, compiled._clip, nominal, limit, got)
    got[:, :, 0] = nominal.T  # the numpy path puts the nominal in column 0
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
    assert np.any(np.abs(got) == limit)  # the clip was exercised


def _obstacle_scene(sim: Any, o_path: TabulatedReference, rig: RigParameters) -> list[Any]:
    return [
        ObstaclePrediction(
            sim.path_point(o_path, 1.0, rig),
            [0.0, 0.0, 0.0],
            0.025,
            position_cov_m2=np.diag([2e-5, 1e-5, 4e-6]),
        ),
        ObstaclePrediction(
            sim.path_point(o_path, 1.4, rig) + np.array([0.1, 0.0, 0.0]),
            [-0.2, 0.0, 0.0],
            0.025,
            position_cov_m2=np.eye(3) * 1e-6,
        ),
    ]


def test_one_iteration_matches_numpy(
    sim: Any, rig: RigParameters, o_path: TabulatedReference
) -> None:
    """Sampling + rollouts + cost + MPPI update, same noise: nominal, costs and ESS agree."""
    kw = {'horizon_steps': N, 'num_samples': 256, 'seed': 4}
    numpy_path = StoMpc(StoMpcConfig(**kw, compiled=False, batch_float32=False), rig)
    compiled = StoMpc(StoMpcConfig(**kw), rig)
    u, du, _ = o_path.sample(np.array(0.6))
    ev = compiled.evaluator
    ctx = ev.context(0.6, u, du, np.zeros(2), o_path, _obstacle_scene(sim, o_path, rig))
    nominal = compiled._tracking_controls(ctx)
    specials = [nominal, np.zeros((N, 2))]
    a = numpy_path._iterate(ctx, nominal, specials)
    b = compiled._iterate(ctx, nominal, specials)
    np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-6)  # updated nominal [rad/s^2]
    np.testing.assert_allclose(b[1], a[1], rtol=0, atol=1e-4)  # effective candidates
    np.testing.assert_allclose(b[2].cost, a[2].cost, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(b[2].violations, a[2].violations)
    assert b[3] == pytest.approx(a[3], rel=1e-5)
    assert np.any(a[2].violations > 0)  # the scene exercises the chance constraint


def test_plans_match_numpy(sim: Any, rig: RigParameters, o_path: TabulatedReference) -> None:
    """A receding-horizon run: same seed, same noise, the same plans (to 1e-5 rad)."""
    kw = {'horizon_steps': N, 'num_samples': 128, 'seed': 9}
    planners = [
        StoMpc(StoMpcConfig(**kw, compiled=False, batch_float32=False), rig),
        StoMpc(StoMpcConfig(**kw), rig),
    ]
    obstacles = _obstacle_scene(sim, o_path, rig)
    runs = []
    for planner in planners:
        u, du, _ = o_path.sample(np.array(0.0))
        plans = []
        for i in range(12):
            plan = planner.plan(0.05 * i, u, du, o_path, obstacles)
            u, du = plan.u[1], plan.du[1]
            plans.append(plan)
        runs.append(plans)
    for a, b in zip(*runs, strict=True):
        assert a.stats.status == b.stats.status
        assert a.feasible == b.feasible
        for name in ('u', 'du', 'tip_m'):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-5)
        np.testing.assert_allclose(b.ddu, a.ddu, rtol=0, atol=1e-3)
        assert b.cost == pytest.approx(a.cost, rel=1e-5, abs=1e-6)
        assert b.min_margin_m == pytest.approx(a.min_margin_m, abs=1e-7)
        assert b.stats.max_torque_nm == pytest.approx(a.stats.max_torque_nm, rel=1e-6)
    assert min(p.min_clearance_m for p in runs[0]) < 0.05  # the obstacles were in play


def test_mppi_update_is_the_softmax_average() -> None:
    rng = np.random.default_rng(2)
    cost = rng.uniform(0.0, 5.0, 50)
    eff = rng.normal(0.0, 2.0, (2, 6, 50))
    nominal = rng.normal(0.0, 1.0, (6, 2))
    gain, lam = 0.01 / 9.0, 0.5
    flat = nominal.T.reshape(-1)
    total = cost + gain * (flat @ eff.reshape(12, -1) - flat @ flat)
    w = np.exp(-(total - total.min()) / lam)
    w /= w.sum()
    out = np.empty((6, 2))
    got = cost.copy()
    ess = kn.mppi_update(got, eff, nominal, gain, lam, out, np.empty(50))
    np.testing.assert_allclose(got, total, rtol=1e-12)
    np.testing.assert_allclose(out, (eff @ w).T, rtol=1e-12, atol=1e-14)
    assert ess == pytest.approx(1.0 / np.sum(w * w), rel=1e-12)


@given(seed=st.integers(0, 2**32 - 1))
@settings(max_examples=20, deadline=None)
def test_plan_torque_and_tips_match_contiro_model(rig: RigParameters, seed: int) -> None:
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.1, 1.1, (9, 2))
    u[0] = 0.0  # straight
    u[1] = [1e-9, 0.0]  # theta -> 0
    du = rng.normal(0.0, 1.0, (9, 2))
    ddu = rng.normal(0.0, 5.0, (9, 2))
    dynamics = NominalDynamics(rig)
    tau = dynamics.inverse_dynamics(u, du, ddu)
    peak = kn.peak_torque(u, du, ddu, *dynamics.kernel_model())
    assert peak == pytest.approx(float(np.max(np.abs(tau))), rel=1e-9)
    tips = np.empty((9, 3))
    kn.tip_positions(u, rig.arm_length_m, tips)
    np.testing.assert_allclose(tips, kinematics.tip_position(u, rig.arm_length_m), atol=1e-14)


def test_budget_is_validated_and_reported(rig: RigParameters, o_path: TabulatedReference) -> None:
    planner = StoMpc(StoMpcConfig(num_samples=64, iterations=2), rig)
    u, du, _ = o_path.sample(np.array(0.0))
    assert planner.plan(0.0, u, du, o_path, []).stats.num_samples == 64
    planner.set_budget(16, 1)
    assert planner.budget == (16, 1)
    stats = planner.plan(0.05, u, du, o_path, []).stats
    assert (stats.num_samples, stats.iterations) == (16, 1)
    for samples, iterations in ((7, 1), (65, 1), (16, 0), (16, 3)):
        with pytest.raises(ValueError):
            planner.set_budget(samples, iterations)


@given(seed=st.integers(0, 2**32 - 1), rho=st.floats(0.0, 0.95))
@settings(max_examples=30, deadline=None)
def test_ar1_recursion_is_the_lowpass_matrix(seed: int, rho: float) -> None:
    """The O(N) recursion equals ``noise_filter_matrix('lowpass')`` (paper's low-passed noise)."""
    from contiro_planner.sto_mpc import noise_filter_matrix

    rng = np.random.default_rng(seed)
    xi = rng.standard_normal((2, N, 40)).astype(np.float32)
    nominal = rng.normal(0.0, 5.0, (N, 2))
    sigma, clip, limit = 3.0, 5.88, 10.0
    filt = sigma * noise_filter_matrix('lowpass', N, rho, 5, 2)
    expected = np.empty((2, N, 40))
    got = np.empty((2, N, 40))
    kn.sample_candidates(xi, filt, clip, nominal, limit, expected)
    kn.sample_candidates_ar1(xi, sigma, rho, clip, nominal, limit, got)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_noise_is_standard_normal(rig: RigParameters) -> None:
    """Box-Muller on the split 24-bit uniforms: N(0, 1), deterministic per seed, in range."""
    draws = np.random.default_rng(0).random(200_000)
    radius = np.empty(draws.size, dtype=np.float32)
    angle = np.empty(draws.size, dtype=np.float32)
    kn.split_uniforms(draws, radius, angle)
    assert radius.min() > 0.0 and radius.max() <= 1.0
    assert angle.min() >= 0.0 and angle.max() < 1.0
    assert abs(np.corrcoef(radius, angle)[0, 1]) < 0.01  # the two halves are independent
    planner = StoMpc(StoMpcConfig(horizon_steps=N, num_samples=4096, seed=5), rig)
    xi = planner._noise(4096).astype(np.float64).ravel()
    assert abs(xi.mean()) < 0.01
    assert xi.std() == pytest.approx(1.0, abs=0.01)
    assert np.mean(np.abs(xi) > 1.96) == pytest.approx(0.05, abs=0.005)
    planner.reset()
    np.testing.assert_array_equal(planner._noise(4096).ravel(), xi.astype(np.float32))


@given(seed=st.integers(0, 2**32 - 1), count=st.integers(0, 4))
@settings(max_examples=30, deadline=None)
def test_context_predicts_every_obstacle(rig: RigParameters, seed: int, count: int) -> None:
    """The batched context equals each obstacle's own eq. (9) prediction and margins."""
    ev = TrajectoryEvaluator(PlannerConfig(horizon_steps=N), rig)
    rng = np.random.default_rng(seed)
    u0 = rng.uniform(-0.8, 0.8, 2)
    obstacles = _obstacles(rng, u0, count)
    ctx = ev.context(0.3, u0, np.zeros(2), np.zeros(2), _Hold(u0), obstacles)
    start_slack = math.inf
    p0 = kinematics.backbone_points(u0, ev.fractions, rig.arm_length_m)
    for j, o in enumerate(obstacles):
        centres, cov = o.predict(ctx.times_s[1:])
        np.testing.assert_allclose(ctx.obstacle_centres[:, j], centres, atol=1e-15)
        np.testing.assert_allclose(ctx.obstacle_cov[:, j], cov, atol=1e-18)
        sigma = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))
        np.testing.assert_allclose(ctx.sigma_max[:, j], sigma, rtol=1e-9, atol=1e-15)
        c0, cov0 = o.predict(ctx.times_s[:1])
        dist = np.min(np.linalg.norm(p0 - c0[0], axis=1))
        sigma0 = math.sqrt(max(float(np.linalg.eigvalsh(cov0[0])[-1]), 0.0))
        slack = dist - o.radius_m - ev.sphere_radius_m - ev.config.safety_distance_m
        start_slack = min(start_slack, slack - ev.z_quantile * sigma0)
    assert ctx.start_slack_m == pytest.approx(start_slack, abs=1e-12) or (
        count == 0 and ctx.start_slack_m == math.inf
    )
    np.testing.assert_allclose(
        ctx.tip_ref, kinematics.tip_position(ctx.u_ref, rig.arm_length_m), atol=1e-14
    )


@given(times=st.lists(st.floats(-5.0, 30.0), min_size=1, max_size=40))
@settings(max_examples=50, deadline=None)
def test_tabulated_reference_kernel_matches_numpy(
    o_path: TabulatedReference, times: list[float]
) -> None:
    """The compiled Hermite table equals its numpy form, inside the grid and held outside."""
    t = np.array(times)
    for got, expected in zip(o_path.sample(t), o_path.sample_numpy(t), strict=True):
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-14)
    u, du, ddu = o_path.sample(np.array(3.0))  # scalar time: (2,) each
    assert u.shape == du.shape == ddu.shape == (2,)


def test_warm_up_leaves_the_plans_unchanged(rig: RigParameters, o_path: TabulatedReference) -> None:
    u, du, _ = o_path.sample(np.array(0.0))
    plans = []
    for warm in (False, True):
        planner = StoMpc(StoMpcConfig(horizon_steps=N, num_samples=64, seed=3), rig)
        if warm:
            planner.warm_up()
        plans.append(planner.plan(0.0, u, du, o_path, []))
    np.testing.assert_array_equal(plans[0].ddu, plans[1].ddu)
