"""Compiled (numba) STO-MPC hot loop: sampling, batched rollout, every cost term, MPPI update.

The same formulas as the readable numpy code in :mod:`contiro_planner.problem` (``rollout``,
``TrajectoryEvaluator.evaluate``) and :mod:`contiro_planner.sto_mpc` (``StoMpc._sample``,
``StoMpc._iterate``), written one sample at a time on plain float64 scalars so that numba
compiles them to loops without temporaries. The numpy code stays the oracle:
``test/contiro_planner/test_kernels.py`` checks these against it.

Layout: component-major ``(axis, step, sample)`` arrays ``(2, N, K)`` as in the numpy path.
Every kernel is ``@kernel`` (nopython, cached, ``nogil``: the replanner solves on a worker
thread beside its ROS executor); none is parallel (the machine's two cores are shared).

Random numbers are not drawn here: the caller fills the standard-normal buffer ``xi`` from its
seeded ``numpy.random.Generator`` (float32 Box-Muller, as the numpy path), so both paths see
the same noise and the plans stay deterministic per seed.

Geometry: the covering spheres sit at the arc fractions ``(2i + 1) / (2M)`` plus the tip
(``problem.collision_fractions``), so their half-angles ``f theta / 2`` are the odd multiples
``(2i + 1) phi`` of ``phi = theta / (4M)`` and the tip is ``2M phi``: one ``sin`` / ``cos``
per sample-step, the others by the angle-addition recurrence (error ~1e-15 over 9 spheres).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from contiro_model import kernels as model_kernels
from contiro_model.jit import kernel

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

__all__ = [
    'NUM_PARAMS',
    'P_LENGTH',
    'evaluate_batch',
    'hermite',
    'mppi_update',
    'peak_torque',
    'rollout_batch',
    'rollout_evaluate',
    'sample_candidates',
    'sample_candidates_ar1',
    'scratch_size',
    'split_uniforms',
    'tip_positions',
]

# Indices of the scalar parameter vector (see TrajectoryEvaluator.kernel_params).
P_LENGTH = 0  # L [m]
P_DT = 1  # dt [s]
P_SPEED_LIMIT = 2  # |du_i| limit [rad/s]
P_MAX_BEND = 3  # theta_max [rad]
P_SPHERE_RADIUS = 4  # covering-sphere radius [m]
P_SAFETY = 5  # d_safe [m]
P_INFLUENCE = 6  # d_min of eq. (11) [m]
P_Z = 7  # z = Phi^-1(confidence)
P_W_JOINT = 8  # [1/rad^2]
P_W_RATE = 9  # [s^2/rad^2]
P_W_TIP = 10  # [1/m^2]
P_TERMINAL = 11  # terminal factor
P_W_EFFORT = 12  # [s^4/rad^2]
P_W_SMOOTH = 13  # [s^4/rad^2]
P_W_SPEED = 14  # [s^2/rad^2]
P_W_CURV = 15  # [1/rad^2]
P_W_ACC = 16  # [s^4/m^2]
P_ACC_LIMIT = 17  # tip acceleration limit [m/s^2]
P_A_O = 18  # A_o of eq. (10)-(11)
P_W_CHANCE = 19  # [1/m^2]
P_VIOLATION = 20  # cost per violating (step, obstacle)
P_SIGMA_EQ11 = 21  # sigma of eq. (10)-(11) [m^2]
P_POINTS = 22  # M covering spheres before the tip
P_CONTINUOUS = 23  # 1.0: continuous eq. (11) (subtract its value at d_min)
NUM_PARAMS = 24


def scratch_size(points: int, samples: int) -> int:
    """Floats of the ``scratch`` buffer the rollout / evaluation kernels need for ``points``
    collision spheres (M + 1 with the tip) and ``samples`` K."""
    return (2 * points + 11) * samples


_THETA_GUARD_RAD = 1e-9


@kernel
def _lo(a: float, b: float) -> float:
    """``min(a, b)`` as a plain compare-select (numba's ``min`` is NaN-aware and keeps loops
    from vectorising); the kernels' operands are finite."""
    return a if a < b else b


@kernel
def _hi(a: float, b: float) -> float:
    """``max(a, b)`` as a plain compare-select (see :func:`_lo`)."""
    return a if a > b else b


@kernel
def _max_sq_distance(u: FloatArray, n: int, r0: float, r1: float) -> float:
    """``max_k |u[:, n, k] - r|^2``, four partial maxima (a float max-reduction in one
    accumulator does not vectorise)."""
    samples = u.shape[2]
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    m3 = 0.0
    k = 0
    while k + 4 <= samples:
        d0 = u[0, n, k] - r0
        d1 = u[1, n, k] - r1
        m0 = _hi(m0, d0 * d0 + d1 * d1)
        d0 = u[0, n, k + 1] - r0
        d1 = u[1, n, k + 1] - r1
        m1 = _hi(m1, d0 * d0 + d1 * d1)
        d0 = u[0, n, k + 2] - r0
        d1 = u[1, n, k + 2] - r1
        m2 = _hi(m2, d0 * d0 + d1 * d1)
        d0 = u[0, n, k + 3] - r0
        d1 = u[1, n, k + 3] - r1
        m3 = _hi(m3, d0 * d0 + d1 * d1)
        k += 4
    while k < samples:
        d0 = u[0, n, k] - r0
        d1 = u[1, n, k] - r1
        m0 = _hi(m0, d0 * d0 + d1 * d1)
        k += 1
    return _hi(_hi(m0, m1), _hi(m2, m3))


@kernel
def split_uniforms(draws: FloatArray, radius: Float32Array, angle: Float32Array) -> None:
    """Two 24-bit float32 uniforms from each 53-bit float64 uniform ``draws[k]`` in [0, 1).

    ``radius`` in (0, 1] (``1 - u``, ready for the log of Box-Muller), ``angle`` in [0, 1);
    both exact in float32 (24-bit integers times 2^-24).
    """
    scale = 2.0**-24
    for k in range(draws.shape[0]):
        bits = np.int64(draws[k] * 9007199254740992.0)  # the 53 random bits, exactly
        radius[k] = np.float32(1.0 - (bits & 0xFFFFFF) * scale)
        angle[k] = np.float32(((bits >> 24) & 0xFFFFFF) * scale)


@kernel
def sample_candidates(
    xi: Float32Array,
    filt: FloatArray,
    clip: float,
    nominal: FloatArray,
    limit: float,
    out: FloatArray,
) -> None:
    """Candidates ``v = clip(U + clip(F xi, +-z_c sigma), +-a_max)`` (2, N, K) into ``out``.

    Paper Sec. 2.2 (1), Gaussian sampling around the nominal ``U`` (N, 2): ``filt`` (N, N) is
    ``sigma F`` (the unit-variance low-pass across the horizon, sigma folded in), ``xi``
    (2, N, K) standard normal, ``clip`` = z_c sigma, ``limit`` = a_max [rad/s^2].
    """
    steps = filt.shape[0]
    samples = xi.shape[2]
    for a in range(2):
        for n in range(steps):
            row = out[a, n]
            for k in range(samples):
                row[k] = 0.0
            for i in range(steps):
                f = filt[n, i]
                if f == 0.0:
                    continue  # the AR(1) low-pass is lower triangular
                src = xi[a, i]
                for k in range(samples):
                    row[k] += f * src[k]
            base = nominal[n, a]
            for k in range(samples):
                e = _lo(_hi(row[k], -clip), clip)
                row[k] = _lo(_hi(base + e, -limit), limit)


@kernel
def sample_candidates_ar1(
    xi: Float32Array,
    sigma: float,
    correlation: float,
    clip: float,
    nominal: FloatArray,
    limit: float,
    out: FloatArray,
) -> None:
    """:func:`sample_candidates` for the AR(1) low-pass filter, by its recursion.

    ``y_0 = x_0``, ``y_k = rho y_{k-1} + sqrt(1 - rho^2) x_k`` (``noise_filter_matrix``
    'lowpass', unit variance), ``eps = sigma y``: O(N) per sample instead of the O(N^2)
    matrix product, the same values to rounding.
    """
    steps = xi.shape[1]
    samples = xi.shape[2]
    gain = math.sqrt(1.0 - correlation * correlation)
    for a in range(2):
        for n in range(steps):
            row = out[a, n]
            src = xi[a, n]
            if n == 0:
                for k in range(samples):
                    row[k] = src[k]
            else:
                prev = out[a, n - 1]
                for k in range(samples):
                    row[k] = correlation * prev[k] + gain * src[k]
        # the recursion needs the unclipped y_{k-1}: clip once every step is filtered
        for n in range(steps):
            row = out[a, n]
            base = nominal[n, a]
            for k in range(samples):
                e = _lo(_hi(sigma * row[k], -clip), clip)
                row[k] = _lo(_hi(base + e, -limit), limit)


@kernel
def rollout_batch(
    u0: FloatArray,
    du0: FloatArray,
    ddu: FloatArray,
    params: FloatArray,
    u: FloatArray,
    du: FloatArray,
    eff: FloatArray,
    speed_excess: FloatArray,
    bend_excess: FloatArray,
    scratch: FloatArray,
) -> None:
    """``problem.rollout`` of the K samples of ``ddu`` (2, N, K) into the output arrays.

    ``du_raw = du0 + dt sum ddu`` clipped per component at the speed limit, the effective
    acceleration from the clipped speeds, the trapezoid rule for ``u`` (exact for
    piecewise-constant acceleration), then the bending limit ``|u| <= theta_max`` by radial
    projection with the outward speed removed (per knot). Steps outside, samples inside: every
    access is contiguous (a per-sample loop strides N K-wide rows, which thrashes L1).
    ``scratch``: at least ``scratch_size(1, K)`` floats (preallocated by the caller: fresh
    memory per call would page-fault on every solve).
    """
    dt = params[P_DT]
    vmax = params[P_SPEED_LIMIT]
    bend = params[P_MAX_BEND]
    limit2 = bend * bend
    inv_dt = 1.0 / dt
    half_dt = 0.5 * dt
    samples = ddu.shape[2]
    # per sample: raw speed (2), clipped speed of the previous knot (2), unprojected u (2)
    state = scratch[: 6 * samples].reshape(6, samples)
    for k in range(samples):
        state[0, k] = du0[0]
        state[1, k] = du0[1]
        state[2, k] = du0[0]
        state[3, k] = du0[1]
        state[4, k] = u0[0]
        state[5, k] = u0[1]
        speed_excess[k] = 0.0
        bend_excess[k] = 0.0
    for n in range(ddu.shape[1]):
        for k in range(samples):
            raw0 = state[0, k] + ddu[0, n, k] * dt
            raw1 = state[1, k] + ddu[1, n, k] * dt
            v0 = _lo(_hi(raw0, -vmax), vmax)
            v1 = _lo(_hi(raw1, -vmax), vmax)
            speed_excess[k] += (raw0 - v0) ** 2 + (raw1 - v1) ** 2
            prev0 = state[2, k]
            prev1 = state[3, k]
            eff[0, n, k] = (v0 - prev0) * inv_dt
            eff[1, n, k] = (v1 - prev1) * inv_dt
            x0 = state[4, k] + half_dt * (prev0 + v0)
            x1 = state[5, k] + half_dt * (prev1 + v1)
            state[0, k] = raw0
            state[1, k] = raw1
            state[2, k] = v0
            state[3, k] = v1
            state[4, k] = x0
            state[5, k] = x1
            q = x0 * x0 + x1 * x1
            if q > limit2:  # rare: project onto |u| = theta_max, drop the outward speed
                theta = math.sqrt(q)
                bend_excess[k] += (theta - bend) ** 2
                scale = bend / _hi(theta, _THETA_GUARD_RAD)
                x0 *= scale
                x1 *= scale
                radial = (v0 * x0 + v1 * x1) / _hi(q * scale * scale, 1e-30)
                if radial > 0.0:
                    v0 -= radial * x0
                    v1 -= radial * x1
            u[0, n, k] = x0
            u[1, n, k] = x1
            du[0, n, k] = v0
            du[1, n, k] = v1


_SERIES_MAX_PHI = 0.4  # |phi| up to which the series below is exact to < 1e-17


_SHORT_SERIES_MAX_PHI = 0.07  # |phi| up to which the short series is exact to < 1e-20


@kernel
def _sin_cos_short(phi: float) -> tuple[float, float]:
    """``(sin phi, cos phi)`` to phi^9 / phi^10, exact to < 1e-20 for ``|phi| <= 0.07``
    (eight covering spheres and any bending up to 2.2 rad: ``phi = theta / 32``)."""
    p2 = phi * phi
    s = phi * (1.0 + p2 * (-1.0 / 6.0 + p2 * (1.0 / 120.0 + p2 * (-1.0 / 5040.0 + p2 / 362880.0))))
    c = 1.0 + p2 * (
        -0.5 + p2 * (1.0 / 24.0 + p2 * (-1.0 / 720.0 + p2 * (1.0 / 40320.0 - p2 / 3628800.0)))
    )
    return s, c


@kernel
def _sin_cos_series(phi: float) -> tuple[float, float]:
    """``(sin phi, cos phi)`` by Taylor series (terms to phi^13 / phi^14), exact to < 1e-17
    for ``|phi| <= 0.4``; branch- and call-free so that loops over samples vectorise."""
    p2 = phi * phi
    s = phi * (
        1.0
        + p2
        * (
            -1.0 / 6.0
            + p2
            * (
                1.0 / 120.0
                + p2
                * (
                    -1.0 / 5040.0
                    + p2 * (1.0 / 362880.0 + p2 * (-1.0 / 39916800.0 + p2 / 6227020800.0))
                )
            )
        )
    )
    c = 1.0 + p2 * (
        -0.5
        + p2
        * (
            1.0 / 24.0
            + p2
            * (
                -1.0 / 720.0
                + p2
                * (
                    1.0 / 40320.0
                    + p2 * (-1.0 / 3628800.0 + p2 * (1.0 / 479001600.0 - p2 / 87178291200.0))
                )
            )
        )
    )
    return s, c


@kernel
def evaluate_batch(
    u: FloatArray,
    du: FloatArray,
    eff: FloatArray,
    speed_excess: FloatArray,
    bend_excess: FloatArray,
    params: FloatArray,
    refs: FloatArray,
    prev_ddu: FloatArray,
    tip0: FloatArray,
    centres: FloatArray,
    norm2: FloatArray,
    radii: FloatArray,
    sigma_max: FloatArray,
    isotropic: BoolArray,
    cov: FloatArray,
    span: IntArray,
    tip: FloatArray,
    cost: FloatArray,
    violations: IntArray,
    min_clear: FloatArray,
    min_margin: FloatArray,
    scratch: FloatArray,
) -> None:
    """``TrajectoryEvaluator.evaluate`` of rolled-out trajectories (2, N, K) into (K,) outputs.

    Per knot n = 1..N (the last weighted ``terminal_factor`` for tracking): tracking
    ``w_u |u - u_ref|^2 + w_du |du - du_ref|^2 + w_tip |p_tip - p_tip,ref|^2``; effort
    ``w_a |ddu|^2`` and smoothness ``w_s |ddu_k - ddu_{k-1}|^2`` (``ddu_{-1}`` = ``prev_ddu``);
    speed / bending excess; tip acceleration ``|p_{k+1} - 2 p_k + p_{k-1}| / dt^2 > a_max``
    on knots 1..N-1; per obstacle the chance constraint ``d >= d_safe + z sigma_n``
    (violation ``v``: ``w_cc v^2 + C``) and paper eq. (10)-(11) ``A_o / (d^2 + 0.06)`` for
    ``d <= d_min``, ``d`` the surface clearance of the closest covering sphere to the obstacle
    predicted by eq. (9), ``sigma_n = sqrt(n^T Sigma n)`` along the line of sight.

    ``refs`` (N, 7): ``u_ref`` (2), ``du_ref`` (2), ``tip_ref`` (3) at knots 1..N; obstacles
    at knots 1..N: ``centres`` (N, J, 3), ``norm2`` (N, J) ``|o|^2``, ``radii`` (J,),
    ``sigma_max`` (N, J), ``isotropic`` (J,), ``cov`` (N, J, 3, 3); ``span`` (N, J, 2) the
    first and last sphere the broad phase found able to reach obstacle j at knot n (none:
    first > last). ``tip`` (3, N, K) receives the tips.
    Knots outside; every innermost loop runs over the K samples, call- and (mostly)
    branch-free, so that LLVM vectorises it.
    """
    length = params[P_LENGTH]
    dt = params[P_DT]
    bend_points = int(params[P_POINTS])
    points = bend_points + 1
    sphere = params[P_SPHERE_RADIUS]
    safety = params[P_SAFETY]
    d_min = params[P_INFLUENCE]
    z = params[P_Z]
    w_u = params[P_W_JOINT]
    w_du = params[P_W_RATE]
    w_tip = params[P_W_TIP]
    w_effort = params[P_W_EFFORT]
    w_smooth = params[P_W_SMOOTH]
    w_acc = params[P_W_ACC]
    acc_limit = params[P_ACC_LIMIT]
    a_o = params[P_A_O]
    w_cc = params[P_W_CHANCE]
    violation_cost = params[P_VIOLATION]
    sigma11 = params[P_SIGMA_EQ11]
    eq11_offset = 0.0
    if params[P_CONTINUOUS] > 0.5:
        eq11_offset = a_o / (d_min * d_min + sigma11)
    inv_dt2 = 1.0 / (dt * dt)
    two_l = 2.0 * length
    quarter = 1.0 / (4.0 * bend_points)
    steps = u.shape[1]
    samples = u.shape[2]
    num_obstacles = radii.shape[0]
    plane = points * samples
    cxy = scratch[:plane].reshape(points, samples)
    cz = scratch[plane : 2 * plane].reshape(points, samples)
    # per sample: sin/cos of phi and 2 phi, 2L/theta, 2L/theta^2, the running sin/cos
    trig = scratch[2 * plane : 2 * plane + 8 * samples].reshape(8, samples)
    lin = scratch[2 * plane + 8 * samples : 2 * plane + 9 * samples]
    best = scratch[2 * plane + 9 * samples : 2 * plane + 10 * samples]
    closest = scratch[2 * plane + 10 * samples : 2 * plane + 11 * samples]  # sphere index
    for k in range(samples):
        cost[k] = speed_excess[k] * params[P_W_SPEED] + bend_excess[k] * params[P_W_CURV]
        violations[k] = 0
        min_clear[k] = math.inf
        min_margin[k] = math.inf
    for n in range(steps):
        weight = params[P_TERMINAL] if n == steps - 1 else 1.0
        # geometry of paper eq. (1): c_xy = 2L sin^2(h)/theta^2, c_z = 2L sin h cos h/theta,
        # h = f theta / 2 = (2i + 1) phi for the spheres, 2M phi for the tip
        # (a loop of its own: a float max-reduction keeps a loop from vectorising)
        largest = _max_sq_distance(u, n, 0.0, 0.0)
        short = math.sqrt(largest) * quarter <= _SHORT_SERIES_MAX_PHI
        for k in range(samples):
            x0 = u[0, n, k]
            x1 = u[1, n, k]
            theta = _hi(math.sqrt(x0 * x0 + x1 * x1), _THETA_GUARD_RAD)
            if short:  # loop-invariant: LLVM unswitches, both loops vectorise
                s1, c1 = _sin_cos_short(theta * quarter)
            else:
                s1, c1 = _sin_cos_series(theta * quarter)
            trig[0, k] = s1
            trig[1, k] = c1
            trig[2, k] = 2.0 * s1 * c1
            trig[3, k] = c1 * c1 - s1 * s1
            r = 1.0 / theta
            trig[4, k] = two_l * r
            trig[5, k] = two_l * r * r
            trig[6, k] = s1
            trig[7, k] = c1
        if math.sqrt(largest) * quarter > _SERIES_MAX_PHI:  # rare (few spheres, large bending)
            for k in range(samples):
                x0 = u[0, n, k]
                x1 = u[1, n, k]
                phi = _hi(math.sqrt(x0 * x0 + x1 * x1), _THETA_GUARD_RAD) * quarter
                if phi > _SERIES_MAX_PHI:
                    s1 = math.sin(phi)
                    c1 = math.cos(phi)
                    trig[0, k] = s1
                    trig[1, k] = c1
                    trig[2, k] = 2.0 * s1 * c1
                    trig[3, k] = c1 * c1 - s1 * s1
                    trig[6, k] = s1
                    trig[7, k] = c1
        # only the spheres some obstacle may reach at this knot are stored
        stored_from = bend_points
        for j in range(num_obstacles):
            if span[n, j, 0] <= span[n, j, 1]:
                stored_from = min(stored_from, span[n, j, 0])
        for p in range(bend_points):
            if p >= stored_from:
                for k in range(samples):
                    sh = trig[6, k]
                    ch = trig[7, k]
                    cxy[p, k] = trig[5, k] * sh * sh
                    cz[p, k] = trig[4, k] * sh * ch
            for k in range(samples):
                # angle addition: (2i + 3) phi = (2i + 1) phi + 2 phi
                sh = trig[6, k]
                ch = trig[7, k]
                trig[6, k] = sh * trig[3, k] + ch * trig[2, k]
                trig[7, k] = ch * trig[3, k] - sh * trig[2, k]
        ref_u0 = refs[n, 0]
        ref_u1 = refs[n, 1]
        ref_du0 = refs[n, 2]
        ref_du1 = refs[n, 3]
        ref_t0 = refs[n, 4]
        ref_t1 = refs[n, 5]
        ref_t2 = refs[n, 6]
        jerk_ref = eff[:, max(n - 1, 0)]  # knot 0 uses prev_ddu instead
        first = n == 0
        for k in range(samples):
            x0 = u[0, n, k]
            x1 = u[1, n, k]
            # tip: 2M phi = (2M + 1) phi - phi
            sh = trig[6, k] * trig[1, k] - trig[7, k] * trig[0, k]
            ch = trig[7, k] * trig[1, k] + trig[6, k] * trig[0, k]
            cxy_tip = trig[5, k] * sh * sh
            cz_tip = trig[4, k] * sh * ch
            cxy[bend_points, k] = cxy_tip
            cz[bend_points, k] = cz_tip
            t0 = cxy_tip * x0
            t1 = cxy_tip * x1
            tip[0, n, k] = t0
            tip[1, n, k] = t1
            tip[2, n, k] = cz_tip
            e0 = x0 - ref_u0
            e1 = x1 - ref_u1
            r0 = du[0, n, k] - ref_du0
            r1 = du[1, n, k] - ref_du1
            g0 = t0 - ref_t0
            g1 = t1 - ref_t1
            g2 = cz_tip - ref_t2
            total = weight * (
                w_u * (e0 * e0 + e1 * e1)
                + w_du * (r0 * r0 + r1 * r1)
                + w_tip * (g0 * g0 + g1 * g1 + g2 * g2)
            )
            a0 = eff[0, n, k]
            a1 = eff[1, n, k]
            j0 = a0 - (prev_ddu[0] if first else jerk_ref[0, k])
            j1 = a1 - (prev_ddu[1] if first else jerk_ref[1, k])
            total += w_effort * (a0 * a0 + a1 * a1) + w_smooth * (j0 * j0 + j1 * j1)
            cost[k] += total
        # tip acceleration centred on knot n - 1 (knots 1..N-1; knot 0 is tip0)
        if n >= 1:
            for k in range(samples):
                if n >= 2:
                    b0 = tip[0, n - 2, k]
                    b1 = tip[1, n - 2, k]
                    b2 = tip[2, n - 2, k]
                else:
                    b0 = tip0[0]
                    b1 = tip0[1]
                    b2 = tip0[2]
                q0 = tip[0, n, k] - 2.0 * tip[0, n - 1, k] + b0
                q1 = tip[1, n, k] - 2.0 * tip[1, n - 1, k] + b1
                q2 = tip[2, n, k] - 2.0 * tip[2, n - 1, k] + b2
                excess = _hi(math.sqrt(q0 * q0 + q1 * q1 + q2 * q2) * inv_dt2 - acc_limit, 0.0)
                cost[k] += w_acc * excess * excess
        # obstacles: chance constraint and paper eq. (10)-(11)
        for j in range(num_obstacles):
            lo = span[n, j, 0]
            hi = span[n, j, 1]
            if lo > hi:
                continue  # no sample can come near this obstacle at this knot
            ox = centres[n, j, 0]
            oy = centres[n, j, 1]
            oz = centres[n, j, 2]
            bz = -2.0 * oz
            # d^2 = c_xy (2L - 2 u.o_xy) - 2 o_z c_z + |o|^2, closest sphere first
            iso = isotropic[j]
            for k in range(samples):
                a = two_l - 2.0 * (u[0, n, k] * ox + u[1, n, k] * oy)
                lin[k] = a
                best[k] = cxy[lo, k] * a + cz[lo, k] * bz
                closest[k] = float(lo)
            for p in range(lo + 1, hi + 1):
                if iso:
                    for k in range(samples):
                        best[k] = _lo(best[k], cxy[p, k] * lin[k] + cz[p, k] * bz)
                else:  # the line of sight needs the closest sphere too
                    for k in range(samples):
                        d2 = cxy[p, k] * lin[k] + cz[p, k] * bz
                        nearer = d2 < best[k]
                        best[k] = d2 if nearer else best[k]
                        closest[k] = float(p) if nearer else closest[k]
            o2 = norm2[n, j]
            margin = radii[j] + sphere
            if iso:
                # short loops touching few arrays each, so that every one vectorises
                need = safety + z * sigma_max[n, j]
                for k in range(samples):
                    clearance = math.sqrt(_hi(best[k] + o2, 1e-12)) - margin
                    min_clear[k] = _lo(min_clear[k], clearance)
                    min_margin[k] = _lo(min_margin[k], clearance - need)
                    violations[k] += 1 if clearance < need else 0
                    miss = _lo(clearance - need, 0.0)
                    dc = _hi(clearance, 0.0)
                    near = a_o / (dc * dc + sigma11) - eq11_offset
                    cost[k] += (
                        w_cc * miss * miss
                        + (violation_cost if clearance < need else 0.0)
                        + (near if clearance <= d_min else 0.0)
                    )
                continue
            for k in range(samples):
                d2min = _hi(best[k] + o2, 1e-12)
                clearance = math.sqrt(d2min) - margin
                # sigma_n = sqrt(n^T Sigma n), n from the obstacle to the closest sphere
                arg = int(closest[k])
                x0 = u[0, n, k]
                x1 = u[1, n, k]
                rx = x0 * cxy[arg, k] - ox
                ry = x1 * cxy[arg, k] - oy
                rz = cz[arg, k] - oz
                quad = (
                    rx * rx * cov[n, j, 0, 0]
                    + ry * ry * cov[n, j, 1, 1]
                    + rz * rz * cov[n, j, 2, 2]
                    + 2.0
                    * (
                        rx * ry * cov[n, j, 0, 1]
                        + rx * rz * cov[n, j, 0, 2]
                        + ry * rz * cov[n, j, 1, 2]
                    )
                )
                slack = clearance - safety - z * math.sqrt(_hi(quad, 0.0) / d2min)
                min_clear[k] = _lo(min_clear[k], clearance)
                min_margin[k] = _lo(min_margin[k], slack)
                if slack < 0.0:
                    cost[k] += w_cc * slack * slack + violation_cost
                    violations[k] += 1
                if clearance <= d_min:
                    dc = _hi(clearance, 0.0)
                    cost[k] += a_o / (dc * dc + sigma11) - eq11_offset


@kernel
def _broad_phase(
    u: FloatArray,
    params: FloatArray,
    centres: FloatArray,
    radii: FloatArray,
    sigma_max: FloatArray,
    span: IntArray,
) -> None:
    """(N, J, 2): first and last sphere of some sample that may reach obstacle j at knot n.

    As ``TrajectoryEvaluator._broad_phase``: sample 0 is the reference; a backbone point at
    arc length s moves at most ``s |du|`` for a change ``du`` of the bending vector (the
    Jacobian of paper eq. (1) has norm <= s / 2), so every sample's sphere p is at least as
    far as sample 0's minus ``s_p max_k |u_k - u_0|``. Pairs with no sphere get (1, 0).
    """
    length = params[P_LENGTH]
    bend_points = int(params[P_POINTS])
    sphere = params[P_SPHERE_RADIUS]
    z = params[P_Z]
    need_base = params[P_SAFETY]
    d_min = params[P_INFLUENCE]
    steps = u.shape[1]
    for n in range(steps):
        r0 = u[0, n, 0]
        r1 = u[1, n, 0]
        spread = math.sqrt(_max_sq_distance(u, n, r0, r1))
        theta = max(math.sqrt(r0 * r0 + r1 * r1), _THETA_GUARD_RAD)
        for j in range(radii.shape[0]):
            need = max(d_min, need_base + z * sigma_max[n, j]) + 1e-6
            span[n, j, 0] = 1
            span[n, j, 1] = 0
            for p in range(bend_points + 1):
                f = (p + 0.5) / bend_points if p < bend_points else 1.0
                h = 0.5 * f * theta
                sh = math.sin(h)
                cxy = 2.0 * length * sh * sh / (theta * theta)
                cz = 2.0 * length * sh * math.cos(h) / theta
                dx = cxy * r0 - centres[n, j, 0]
                dy = cxy * r1 - centres[n, j, 1]
                dz = cz - centres[n, j, 2]
                lower = math.sqrt(dx * dx + dy * dy + dz * dz) - length * f * spread
                if lower - radii[j] - sphere <= need:
                    if span[n, j, 0] > span[n, j, 1]:
                        span[n, j, 0] = p
                    span[n, j, 1] = p


@kernel
def rollout_evaluate(
    u0: FloatArray,
    du0: FloatArray,
    ddu: FloatArray,
    params: FloatArray,
    refs: FloatArray,
    prev_ddu: FloatArray,
    tip0: FloatArray,
    centres: FloatArray,
    norm2: FloatArray,
    radii: FloatArray,
    sigma_max: FloatArray,
    isotropic: BoolArray,
    cov: FloatArray,
    span: IntArray,
    u: FloatArray,
    du: FloatArray,
    eff: FloatArray,
    speed_excess: FloatArray,
    bend_excess: FloatArray,
    tip: FloatArray,
    cost: FloatArray,
    violations: IntArray,
    min_clear: FloatArray,
    min_margin: FloatArray,
    scratch: FloatArray,
) -> None:
    """Roll out and evaluate all K candidates ``ddu`` (2, N, K) (``rollout`` + ``evaluate``).

    With K > 1 the broad phase (sample 0 the reference) skips the (knot, obstacle, sphere)
    combinations no sample can reach, as the numpy evaluator does (``span`` (N, J, 2) scratch);
    with K = 1 every one is evaluated. ``scratch``: ``scratch_size(M + 1, K)`` floats.
    """
    rollout_batch(u0, du0, ddu, params, u, du, eff, speed_excess, bend_excess, scratch)
    if ddu.shape[2] > 1:
        _broad_phase(u, params, centres, radii, sigma_max, span)
    else:
        span[:, :, 0] = 0
        span[:, :, 1] = int(params[P_POINTS])
    evaluate_batch(
        u,
        du,
        eff,
        speed_excess,
        bend_excess,
        params,
        refs,
        prev_ddu,
        tip0,
        centres,
        norm2,
        radii,
        sigma_max,
        isotropic,
        cov,
        span,
        tip,
        cost,
        violations,
        min_clear,
        min_margin,
        scratch,
    )


@kernel
def mppi_update(
    cost: FloatArray,
    eff: FloatArray,
    nominal: FloatArray,
    control_gain: float,
    temperature: float,
    out: FloatArray,
    weights: FloatArray,
) -> float:
    """MPPI weighted screening (Williams et al. 2017) into ``out`` (N, 2); returns the ESS.

    Adds the control cost ``gamma / sigma^2 U^T (v - U)`` (``control_gain`` = gamma /
    sigma^2) to ``cost`` (K,) in place, then ``w = softmax(-(S - min S) / lambda)`` and
    ``U <- sum_k w_k v_k`` over the effective controls ``eff`` (2, N, K); ``weights`` (>= K)
    receives the normalised weights.
    """
    steps = eff.shape[1]
    samples = eff.shape[2]
    if control_gain > 0.0:
        uu = 0.0
        for n in range(steps):
            uu += nominal[n, 0] * nominal[n, 0] + nominal[n, 1] * nominal[n, 1]
        for k in range(samples):
            cost[k] -= control_gain * uu
        for a in range(2):
            for n in range(steps):
                g = control_gain * nominal[n, a]
                row = eff[a, n]
                for k in range(samples):
                    cost[k] += g * row[k]
    lowest = math.inf
    for k in range(samples):
        lowest = min(lowest, cost[k])
    total = 0.0
    inv_t = 1.0 / temperature
    for k in range(samples):
        w = math.exp(-(cost[k] - lowest) * inv_t)
        weights[k] = w
        total += w
    square = 0.0
    for k in range(samples):
        weights[k] /= total
        square += weights[k] * weights[k]
    for a in range(2):
        for n in range(steps):
            out[n, a] = _dot(weights, eff[a, n])
    return 1.0 / square


@kernel
def _dot(x: FloatArray, y: FloatArray) -> float:
    """``sum_k x_k y_k`` over ``y``'s length, four partial sums (one accumulator is a
    latency-bound chain that does not vectorise)."""
    size = y.shape[0]
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    k = 0
    while k + 4 <= size:
        s0 += x[k] * y[k]
        s1 += x[k + 1] * y[k + 1]
        s2 += x[k + 2] * y[k + 2]
        s3 += x[k + 3] * y[k + 3]
        k += 4
    while k < size:
        s0 += x[k] * y[k]
        k += 1
    return (s0 + s1) + (s2 + s3)


@kernel
def peak_torque(
    u: FloatArray,
    du: FloatArray,
    ddu: FloatArray,
    fractions: FloatArray,
    masses_kg: FloatArray,
    model: FloatArray,
) -> float:
    """``max |tau|`` [N m] over the knots (rows of (T, 2) arrays) of paper eq. (4) inverse
    dynamics ``tau = Q ddu + F du + E + psi_f`` (``contiro_model.kernels.inverse_dynamics``)."""
    peak = 0.0
    for i in range(u.shape[0]):
        t0, t1 = model_kernels.inverse_dynamics(
            u[i, 0], u[i, 1], du[i, 0], du[i, 1], ddu[i, 0], ddu[i, 1], fractions, masses_kg, model
        )
        peak = max(peak, abs(t0), abs(t1))
    return peak


@kernel
def tip_positions(u: FloatArray, length_m: float, out: FloatArray) -> None:
    """Tips (T, 3) [m] of bending vectors ``u`` (T, 2) (paper eq. (1),
    ``contiro_model.kernels.tip_position``)."""
    for i in range(u.shape[0]):
        x, y, z = model_kernels.tip_position(u[i, 0], u[i, 1], length_m)
        out[i, 0] = x
        out[i, 1] = y
        out[i, 2] = z


@kernel
def hermite(
    t_s: FloatArray,
    t0_s: float,
    step_s: float,
    u: FloatArray,
    du: FloatArray,
    ddu: FloatArray,
    out: FloatArray,
) -> None:
    """``TabulatedReference.sample``: (u, du, ddu) at ``t_s`` (T,) into ``out`` (3, T, 2).

    ``u`` cubic-Hermite from the tabulated ``(u, du)``, ``du`` from ``(du, ddu)``, ``ddu``
    linear, on the grid ``t0 + step i`` (C knots); the end values are held outside it.
    """
    count = u.shape[0]
    for m in range(t_s.shape[0]):
        x = (t_s[m] - t0_s) / step_s
        x = min(max(x, 0.0), count - 1.0)
        i = min(math.floor(x), count - 2)
        s = x - i
        s2 = s * s
        s3 = s2 * s
        h00 = 2 * s3 - 3 * s2 + 1
        h10 = s3 - 2 * s2 + s
        h01 = -2 * s3 + 3 * s2
        h11 = s3 - s2
        for a in range(2):
            out[0, m, a] = (
                h00 * u[i, a]
                + h10 * du[i, a] * step_s
                + h01 * u[i + 1, a]
                + h11 * du[i + 1, a] * step_s
            )
            out[1, m, a] = (
                h00 * du[i, a]
                + h10 * ddu[i, a] * step_s
                + h01 * du[i + 1, a]
                + h11 * ddu[i + 1, a] * step_s
            )
            out[2, m, a] = (1.0 - s) * ddu[i, a] + s * ddu[i + 1, a]
