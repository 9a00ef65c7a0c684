"""Compiled (numba) step of the mock plant: servos, cables, arm and flexible mode, per 1 ms.

The same formulas as ``Plant._step_once`` / ``Plant._servo_substeps`` / ``Plant._tip_force``
(the readable numpy plant stays the oracle: ``test/contiro_mock_hardware/test_plant_kernels.py``
checks this kernel against it step by step and over multi-second runs), written on plain floats
so that numba compiles them to loops without temporaries, and advancing several steps per call
(one Python round trip for all the steps between two device I/O points of the mock).

Physics (see the module docstring of ``plant.py`` and docs/mock_hardware.md):

* cables: stretch ``e_i = r_p q_i + dl_i(u) + e_0`` with ``dl = A u`` (paper eq. (3)), pull-only
  tension ``T_i = max(0, k_c e_i + c_c de_i)``, capstan friction over the wrap angle;
* servos: MX-64 shaft with linearly implicit gear friction, torque lag, torque-speed limit,
  position PD(+I) on the quantised encoder, overload and thermal shutdown;
* arm: Lagrange's equations in ``q = [u, w]`` with the tabulated mass matrix, gravity map and
  Christoffel form (the plant's richer version of paper eq. (4), the difference being the
  lumped ``X`` of paper eq. (7)), semi-implicit Euler with the damping implicit.

The state lives in caller-owned arrays (updated in place): ``q`` (4,), ``v`` (4,), ``servos``
(4, ``SERVO_FIELDS``), ``random_torque`` (2,), ``out`` (``OUT_SIZE``,); constants in ``consts``
(``CONST_SIZE``,), current parameters in ``params`` (``PARAM_SIZE``,).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from contiro_mock_hardware.dynamixel_tables import HardwareErrorBit
from contiro_model.jit import kernel
from contiro_model.kernels import shape_functions_at

FloatArray = NDArray[np.float64]

__all__ = [
    'CHAIN_WORK_SIZE',
    'CONST_SIZE',
    'IMU_OUT_SIZE',
    'OUT_SIZE',
    'PARAM_SIZE',
    'SERVO_FIELDS',
    'advance',
    'chain_forces',
    'imu',
    'servo_substeps',
]

# servo rows: mode code (0 off, 1 torque, 2 position), goal [N m | rad], shaft angle [rad],
# velocity [rad/s], torque [N m], integral [rad s], temperature [degC], overload timer [s],
# hardware error bits
S_MODE, S_GOAL, S_Q, S_V, S_TORQUE, S_INTEGRAL, S_TEMP, S_OVERLOAD, S_ERROR = range(9)
SERVO_FIELDS = 9
MODE_OFF, MODE_TORQUE, MODE_POSITION = 0.0, 1.0, 2.0

# constants (SI)
(
    C_RP,
    C_KC,
    C_CC,
    C_E0,
    C_MU,
    C_WRAP0,
    C_VS,
    C_RES,
    C_TAU_LIM,
    C_V_NL,
    C_INERTIA,
    C_B_VISC,
    C_T_COUL,
    C_V_F,
    C_TORQUE_TC,
    C_KP,
    C_KI,
    C_KD,
    C_KT,
    C_R_W,
    C_C_TH,
    C_R_TH,
    C_AMB,
    C_T_LIM,
    C_SAT_FRAC,
    C_T_OVER,
    C_N_SUB,
    C_DISK_MASS,
    C_GX,
    C_GY,
    C_GZ,
    C_K_B,
    C_C3,
    C_D_B,
    C_K_W0,
    C_C_W0,
    C_MAX_BEND,
    C_STOP_K,
    C_STOP_D,
    C_DIST_STD,
    C_DIST_BW,
    C_TABLE_STEP,
    C_TABLE_N,
) = range(43)
CONST_SIZE = 43

# current (perturbable) parameters
P_PAYLOAD, P_STIFFNESS, P_DAMPING, P_MASS, P_FRICTION = range(5)
PARAM_SIZE = 5

# outputs of the last step: ddq (4), tension (4), at the servo (4), at the tip (4), tip force (3)
O_DDQ, O_TENSION, O_TENSION_SERVO, O_TENSION_TIP, O_TIP_FORCE = 0, 4, 8, 12, 16
OUT_SIZE = 19

_BLOCK = 104  # per mass group in a table row: M (16), G (12), Christoffel C (64), B (12)
_ROW = 2 * _BLOCK + 12  # + the tip's Jq (12)
# Plain ints: the compiled kernels take module globals as constants.
HW_ERROR_OVERLOAD = int(HardwareErrorBit.OVERLOAD)
HW_ERROR_OVERHEAT = int(HardwareErrorBit.OVERHEATING)


@kernel
def _shutdown(servos: FloatArray, i: int, bit: int) -> None:
    servos[i, S_ERROR] = float(int(servos[i, S_ERROR]) | bit)
    servos[i, S_MODE] = MODE_OFF
    servos[i, S_TORQUE] = 0.0
    servos[i, S_INTEGRAL] = 0.0


@kernel
def _servo_substeps(
    dt: float,
    u0: float,
    u1: float,
    du0: float,
    du1: float,
    theta: float,
    servos: FloatArray,
    consts: FloatArray,
    params: FloatArray,
    cable_a: FloatArray,
    out: FloatArray,
    mean_tip: FloatArray,
    dl: FloatArray,
    ddl: FloatArray,
) -> None:
    """The 4 servo shafts over ``dt`` (``Plant._servo_substeps``); mean tip tensions [N].

    The CC arm's cable path changes ``dl = A u``, ``ddl = A du`` (paper eq. (3)) into the
    scratch ``dl``, ``ddl`` (4,), then :func:`servo_substeps`.
    """
    for i in range(4):
        dl[i] = cable_a[i, 0] * u0 + cable_a[i, 1] * u1
        ddl[i] = cable_a[i, 0] * du0 + cable_a[i, 1] * du1
    servo_substeps(dt, dl, ddl, theta, servos, consts, params, out, mean_tip)


@kernel
def servo_substeps(
    dt: float,
    dl: FloatArray,
    ddl: FloatArray,
    theta: float,
    servos: FloatArray,
    consts: FloatArray,
    params: FloatArray,
    out: FloatArray,
    mean_tip: FloatArray,
) -> None:
    """The 4 servo shafts and cables over ``dt``; mean tip tensions [N] into ``mean_tip``.

    ``dl`` (4,) [m]: each cable's path length through the arm less its straight-arm length at
    the start of ``dt``, ``ddl`` (4,) [m/s] its rate (held over ``dt``); ``theta`` [rad] the
    arm's total bending (the capstan wrap). Any arm model supplies them: the CC plant from
    ``A u`` (paper eq. (3)), the MuJoCo chain from its spatial tendons.
    """
    n_sub = int(consts[C_N_SUB])
    h = dt / n_sub
    rp = consts[C_RP]
    kc = consts[C_KC]
    cc = consts[C_CC]
    e0 = consts[C_E0]
    mu_half = 0.5 * consts[C_MU] * params[P_FRICTION]
    wrap = theta + consts[C_WRAP0]
    vs = consts[C_VS]
    res = consts[C_RES]
    tau_lim = consts[C_TAU_LIM]
    v_nl = consts[C_V_NL]
    inertia = consts[C_INERTIA]
    b_visc = consts[C_B_VISC]
    t_coul = consts[C_T_COUL]
    v_f = consts[C_V_F]
    lag = 1.0 - math.exp(-h / consts[C_TORQUE_TC])
    kp = consts[C_KP]
    ki = consts[C_KI]
    kd = consts[C_KD]
    kt = consts[C_KT]
    r_w = consts[C_R_W]
    c_th = consts[C_C_TH]
    r_th = consts[C_R_TH]
    amb = consts[C_AMB]
    t_lim = consts[C_T_LIM]
    sat_frac = consts[C_SAT_FRAC]
    t_over = consts[C_T_OVER]
    int_cap = tau_lim / ki if ki > 0.0 else 0.0
    for i in range(4):
        mean_tip[i] = 0.0
    for k in range(n_sub):
        tau_k = (k + 0.5) * h
        for i in range(4):
            rate = ddl[i]
            stretch = rp * servos[i, S_Q] + dl[i] + rate * tau_k + e0
            if stretch > 0.0:
                tension = max(0.0, kc * stretch + cc * (rp * servos[i, S_V] + rate))
            else:
                tension = 0.0
            # capstan friction: the cable slides toward the servo at -ddl
            gain = math.exp(mu_half * wrap * math.tanh(-rate / vs))
            t_servo = tension * gain
            t_tip = tension / gain
            mean_tip[i] += t_tip / n_sub
            out[O_TENSION + i] = tension
            out[O_TENSION_SERVO + i] = t_servo
            out[O_TENSION_TIP + i] = t_tip
            mode = servos[i, S_MODE]
            vel = servos[i, S_V]
            if mode == MODE_TORQUE:
                demand = servos[i, S_GOAL]
            elif mode == MODE_POSITION:
                measured = res * np.rint(servos[i, S_Q] / res)
                err = servos[i, S_GOAL] - measured
                if ki > 0.0:
                    servos[i, S_INTEGRAL] = min(
                        max(servos[i, S_INTEGRAL] + err * h, -int_cap), int_cap
                    )
                demand = kp * err + ki * servos[i, S_INTEGRAL] - kd * vel
            else:
                demand = 0.0
            if mode == MODE_OFF:
                servos[i, S_TORQUE] = 0.0
                servos[i, S_OVERLOAD] = 0.0
            else:
                limit = tau_lim
                if demand * vel > 0.0:
                    limit = tau_lim * max(0.0, 1.0 - abs(vel) / v_nl)
                command = min(max(demand, -limit), limit)
                torque = servos[i, S_TORQUE] + lag * (command - servos[i, S_TORQUE])
                if torque * vel > 0.0:  # back-EMF: no drive beyond no-load speed
                    cap = tau_lim * max(0.0, 1.0 - abs(vel) / v_nl)
                    torque = min(max(torque, -cap), cap)
                servos[i, S_TORQUE] = torque
                if abs(demand) >= sat_frac * tau_lim:
                    servos[i, S_OVERLOAD] += h
                    if servos[i, S_OVERLOAD] > t_over:
                        _shutdown(servos, i, HW_ERROR_OVERLOAD)
                else:
                    servos[i, S_OVERLOAD] = 0.0
            # shaft: J dv = torque - r_p T_servo - friction(v), friction linearly implicit
            th = math.tanh(vel / v_f)
            fric = t_coul * th + b_visc * vel
            dfric = t_coul * (1.0 - th * th) / v_f + b_visc
            acc_num = servos[i, S_TORQUE] - rp * t_servo - fric
            vel += h * acc_num / (inertia + h * dfric)
            servos[i, S_V] = vel
            servos[i, S_Q] += h * vel
            # thermal: C dT/dt = I^2 R - (T - T_amb) / R_th
            current = servos[i, S_TORQUE] / kt
            heat = current * current * r_w - (servos[i, S_TEMP] - amb) / r_th
            servos[i, S_TEMP] += h * heat / c_th
            if servos[i, S_TEMP] > t_lim:
                _shutdown(servos, i, HW_ERROR_OVERHEAT)


@kernel
def _random_torque_step(
    random_torque: FloatArray, consts: FloatArray, dt: float, noise0: float, noise1: float
) -> None:
    """One exact step ``dt`` of the Ornstein-Uhlenbeck generalized torque on ``u`` (2,) [N m]
    (std ``C_DIST_STD``, bandwidth ``C_DIST_BW``) from two standard normal draws."""
    decay = math.exp(-2.0 * math.pi * consts[C_DIST_BW] * dt)
    scale = consts[C_DIST_STD] * math.sqrt(1.0 - decay * decay)
    random_torque[0] = decay * random_torque[0] + scale * noise0
    random_torque[1] = decay * random_torque[1] + scale * noise1


@kernel
def _tip_force(
    t: float,
    dt: float,
    impulses: FloatArray,
    windows: FloatArray,
    sinusoids: FloatArray,
    out: FloatArray,
) -> None:
    """Tip force [N] averaged over ``[t, t + dt)`` into ``out`` (``Plant._tip_force``).

    Rows: impulses ``(t_s, duration_s, Jx, Jy, Jz)``, windows ``(t_start, t_end, Fx, Fy, Fz)``,
    sinusoids ``(t_start, t_end, Ax, Ay, Az, f_hz, phase_rad)``.
    """
    fx = 0.0
    fy = 0.0
    fz = 0.0
    t1 = t + dt
    for r in range(impulses.shape[0]):
        start = impulses[r, 0]
        dur = impulses[r, 1]
        overlap = min(t1, start + dur) - max(t, start)
        if overlap > 0.0:
            scale = overlap / (dur * dt)
            fx += impulses[r, 2] * scale
            fy += impulses[r, 3] * scale
            fz += impulses[r, 4] * scale
    for r in range(windows.shape[0]):
        overlap = min(t1, windows[r, 1]) - max(t, windows[r, 0])
        if overlap > 0.0:
            scale = overlap / dt
            fx += windows[r, 2] * scale
            fy += windows[r, 3] * scale
            fz += windows[r, 4] * scale
    mid = t + 0.5 * dt
    for r in range(sinusoids.shape[0]):
        if sinusoids[r, 0] <= mid < sinusoids[r, 1]:
            arg = 2.0 * math.pi * sinusoids[r, 5] * (mid - sinusoids[r, 0]) + sinusoids[r, 6]
            s = math.sin(arg)
            fx += sinusoids[r, 2] * s
            fy += sinusoids[r, 3] * s
            fz += sinusoids[r, 4] * s
    out[O_TIP_FORCE] = fx
    out[O_TIP_FORCE + 1] = fy
    out[O_TIP_FORCE + 2] = fz


@kernel
def _lookup(table: FloatArray, step: float, n: int, u0: float, u1: float, row: FloatArray) -> None:
    """Bilinear interpolation of the kinematic table at ``u`` into ``row`` (``Plant._lookup``)."""
    n2 = 2 * n - 1
    x = u0 / step + n
    y = u1 / step + n
    i = min(max(math.floor(x), 0), n2)
    j = min(max(math.floor(y), 0), n2)
    fx = min(max(x - i, 0.0), 1.0)
    fy = min(max(y - j, 0.0), 1.0)
    w00 = (1.0 - fx) * (1.0 - fy)
    w01 = (1.0 - fx) * fy
    w10 = fx * (1.0 - fy)
    w11 = fx * fy
    for r in range(_ROW):
        row[r] = (
            w00 * table[i, j, r]
            + w01 * table[i, j + 1, r]
            + w10 * table[i + 1, j, r]
            + w11 * table[i + 1, j + 1, r]
        )


@kernel
def _solve(aug: FloatArray, lo: int, hi: int, x: FloatArray) -> None:
    """Solve the block ``[lo, hi)`` of ``aug = [A | b]`` (4, 5), Gaussian elimination with
    partial pivoting (as LAPACK's LU); ``x`` outside the block is set to 0."""
    for i in range(4):
        x[i] = 0.0
    for c in range(lo, hi):
        p = c
        best = abs(aug[c, c])
        for r in range(c + 1, hi):
            if abs(aug[r, c]) > best:
                best = abs(aug[r, c])
                p = r
        if p != c:
            for k in range(lo, 5):
                tmp = aug[c, k]
                aug[c, k] = aug[p, k]
                aug[p, k] = tmp
        piv = aug[c, c]
        for r in range(c + 1, hi):
            f = aug[r, c] / piv
            if f != 0.0:
                for k in range(c, 5):
                    aug[r, k] -= f * aug[c, k]
    for c in range(hi - 1, lo - 1, -1):
        acc = aug[c, 4]
        for k in range(c + 1, hi):
            acc -= aug[c, k] * x[k]
        x[c] = acc / aug[c, c]


@kernel
def _step_once(
    t: float,
    dt: float,
    q: FloatArray,
    v: FloatArray,
    servos: FloatArray,
    consts: FloatArray,
    params: FloatArray,
    cable_a: FloatArray,
    table: FloatArray,
    random_torque: FloatArray,
    noise0: float,
    noise1: float,
    impulses: FloatArray,
    windows: FloatArray,
    sinusoids: FloatArray,
    has_forces: bool,
    block_lo: int,
    block_hi: int,
    out: FloatArray,
    work: FloatArray,
) -> None:
    """One integration step ``dt`` (``Plant._step_once``)."""
    u0 = q[0]
    u1 = q[1]
    du0 = v[0]
    du1 = v[1]
    theta = math.hypot(u0, u1)
    mean_tip = work[0:4]
    row = work[4 : 4 + _ROW]
    force = work[4 + _ROW : 8 + _ROW]
    v_new = work[8 + _ROW : 12 + _ROW]
    aug = work[12 + _ROW : 32 + _ROW].reshape((4, 5))
    dl = work[32 + _ROW : 36 + _ROW]
    ddl = work[36 + _ROW : 40 + _ROW]

    # --- servos and cables (sub-stepped), mean tip tension for the arm
    _servo_substeps(
        dt, u0, u1, du0, du1, theta, servos, consts, params, cable_a, out, mean_tip, dl, ddl
    )

    # --- arm: tabulated kinematic sums at u
    _lookup(table, consts[C_TABLE_STEP], int(consts[C_TABLE_N]), u0, u1, row)
    m_d = consts[C_DISK_MASS] * params[P_MASS]
    m_t = params[P_PAYLOAD]
    gx = consts[C_GX]
    gy = consts[C_GY]
    gz = consts[C_GZ]
    for i in range(4):
        # gravity map G g
        acc = 0.0
        for a in range(3):
            g_a = gx if a == 0 else (gy if a == 1 else gz)
            acc += (m_d * row[16 + 3 * i + a] + m_t * row[_BLOCK + 16 + 3 * i + a]) * g_a
        # velocity terms C_ikl dq_k dq_l
        for k in range(4):
            for m in range(4):
                idx = 28 + 16 * i + 4 * k + m
                acc -= (m_d * row[idx] + m_t * row[_BLOCK + idx]) * v[k] * v[m]
        force[i] = acc
    w0 = q[2]
    w1 = q[3]
    for i in range(2):
        # O(w) gravity on u: B_lab g_a w_b
        acc = 0.0
        for a in range(3):
            g_a = gx if a == 0 else (gy if a == 1 else gz)
            idx = 92 + 6 * i + 2 * a
            acc += (m_d * row[idx] + m_t * row[_BLOCK + idx]) * g_a * w0
            acc += (m_d * row[idx + 1] + m_t * row[_BLOCK + idx + 1]) * g_a * w1
        force[i] += acc
    # elastic backbone (hardening), damping, mechanical bending stop
    k_b = consts[C_K_B] * params[P_STIFFNESS]
    k_eff = k_b * (1.0 + consts[C_C3] * theta * theta)
    d_b = consts[C_D_B] * params[P_DAMPING]
    f_u0 = -k_eff * u0
    f_u1 = -k_eff * u1
    k_w = consts[C_K_W0] * params[P_STIFFNESS]
    c_w = consts[C_C_W0] * params[P_DAMPING]
    d00 = d_b
    d01 = 0.0
    d11 = d_b
    excess = theta - consts[C_MAX_BEND]
    if excess > 0.0:
        n0 = u0 / theta
        n1 = u1 / theta
        push = consts[C_STOP_K] * excess
        f_u0 -= push * n0
        f_u1 -= push * n1
        d_stop = consts[C_STOP_D]
        d00 += d_stop * n0 * n0
        d01 += d_stop * n0 * n1
        d11 += d_stop * n1 * n1
    # cable generalized force tau = -A^T T_tip (contract)
    f_u0 -= (
        cable_a[0, 0] * mean_tip[0]
        + cable_a[1, 0] * mean_tip[1]
        + cable_a[2, 0] * mean_tip[2]
        + cable_a[3, 0] * mean_tip[3]
    )
    f_u1 -= (
        cable_a[0, 1] * mean_tip[0]
        + cable_a[1, 1] * mean_tip[1]
        + cable_a[2, 1] * mean_tip[2]
        + cable_a[3, 1] * mean_tip[3]
    )
    if consts[C_DIST_STD] > 0.0:
        _random_torque_step(random_torque, consts, dt, noise0, noise1)
        f_u0 += random_torque[0]
        f_u1 += random_torque[1]
    force[0] += f_u0
    force[1] += f_u1
    force[2] += -k_w * w0
    force[3] += -k_w * w1
    if has_forces:
        _tip_force(t, dt, impulses, windows, sinusoids, out)
        for i in range(4):
            force[i] += (
                out[O_TIP_FORCE] * row[2 * _BLOCK + i]
                + out[O_TIP_FORCE + 1] * row[2 * _BLOCK + 4 + i]
                + out[O_TIP_FORCE + 2] * row[2 * _BLOCK + 8 + i]
            )
    else:
        out[O_TIP_FORCE] = 0.0
        out[O_TIP_FORCE + 1] = 0.0
        out[O_TIP_FORCE + 2] = 0.0

    # semi-implicit Euler: (M + dt D) v+ = M v + dt F(q, v),  q+ = q + dt v+
    for i in range(4):
        rhs = dt * force[i]
        for j in range(4):
            mij = m_d * row[4 * i + j] + m_t * row[_BLOCK + 4 * i + j]
            aug[i, j] = mij
            rhs += mij * v[j]
        aug[i, 4] = rhs
    aug[0, 0] += dt * d00
    aug[0, 1] += dt * d01
    aug[1, 0] += dt * d01
    aug[1, 1] += dt * d11
    aug[2, 2] += dt * c_w
    aug[3, 3] += dt * c_w
    _solve(aug, block_lo, block_hi, v_new)
    for i in range(4):
        out[O_DDQ + i] = (v_new[i] - v[i]) / dt
        v[i] = v_new[i]
        q[i] = q[i] + dt * v_new[i]


WORK_SIZE = 40 + _ROW


@kernel
def advance(
    steps: int,
    dt: float,
    arm_substeps: int,
    t: float,
    q: FloatArray,
    v: FloatArray,
    servos: FloatArray,
    consts: FloatArray,
    params: FloatArray,
    cable_a: FloatArray,
    table: FloatArray,
    random_torque: FloatArray,
    noise: FloatArray,
    impulses: FloatArray,
    windows: FloatArray,
    sinusoids: FloatArray,
    block_lo: int,
    block_hi: int,
    out: FloatArray,
    work: FloatArray,
) -> float:
    """``steps`` plant steps of ``dt`` [s], each in ``arm_substeps`` equal parts; returns the
    new time [s].

    ``noise`` (steps * arm_substeps, 2): the standard normal draws of the random torque, one
    row per internal step (the numpy plant draws them one pair at a time from the same
    generator, so a block drawn at once gives the same stream); empty without the random
    torque. Scripted one-shot events (payload, parameters) are the caller's: it stops a call
    where one falls due.
    """
    has_forces = impulses.shape[0] + windows.shape[0] + sinusoids.shape[0] > 0
    h = dt / arm_substeps
    k = 0
    for _ in range(steps):
        for _ in range(arm_substeps):
            n0 = 0.0
            n1 = 0.0
            if noise.shape[0] > 0:
                n0 = noise[k, 0]
                n1 = noise[k, 1]
            _step_once(
                t,
                h,
                q,
                v,
                servos,
                consts,
                params,
                cable_a,
                table,
                random_torque,
                n0,
                n1,
                impulses,
                windows,
                sinusoids,
                has_forces,
                block_lo,
                block_hi,
                out,
                work,
            )
            t = t + h
            k += 1
    return t


IMU_OUT_SIZE = 24  # specific force (3), rate (3), tip Jacobian (3 x 2), tip rotation (3 x 3)


@kernel
def imu(
    q: FloatArray,
    v: FloatArray,
    ddq: FloatArray,
    length_m: float,
    gravity: FloatArray,
    out: FloatArray,
) -> None:
    """Tip IMU of ``Plant._imu``: ``f = R^T (a_tip - g)``, ``omega = vee(R^T dR/dt)``.

    ``a_tip = J ddu + d2p/du2 [du, du] + N ddw + 2 Ndot dw + (dN/du ddu) w`` with ``p`` the tip
    of paper eq. (1) (``J``, ``d2p/du2`` as ``kinematics.backbone_point_derivatives`` at
    ``f = 1``) and ``R = I + S K + C K^2`` (``kinematics.tip_rotation``); ``dR/du`` analytic
    here (the numpy plant takes central differences, h = 1e-6 rad). Writes
    ``out = [f (3), omega (3), J (3x2 row-major), R (3x3 row-major)]``.
    """
    u0 = q[0]
    u1 = q[1]
    du0 = v[0]
    du1 = v[1]
    c0, c1, c2, s0, s1, s2 = shape_functions_at(u0 * u0 + u1 * u1)
    length = length_m
    uu = (u0, u1)
    dd = (du0, du1)
    # tip Jacobian (3, 2) and H[du, du] (3,)
    jac = np.empty((3, 2))
    hdd = np.zeros(3)
    for i in range(2):
        for a in range(2):
            jac[i, a] = length * ((c0 if i == a else 0.0) + 2.0 * c1 * uu[i] * uu[a])
    for a in range(2):
        jac[2, a] = 2.0 * length * s1 * uu[a]
    for a in range(2):
        for b in range(2):
            d_ab = 1.0 if a == b else 0.0
            for i in range(2):
                d_ia = 1.0 if i == a else 0.0
                d_ib = 1.0 if i == b else 0.0
                h = length * (
                    2.0 * c1 * (d_ia * uu[b] + d_ib * uu[a] + d_ab * uu[i])
                    + 4.0 * c2 * uu[i] * uu[a] * uu[b]
                )
                hdd[i] += h * dd[a] * dd[b]
            hz = 2.0 * length * (s1 * d_ab + 2.0 * s2 * uu[a] * uu[b])
            hdd[2] += hz * dd[a] * dd[b]
    # R = I + S K + C K^2, K = [k]x with k = (-uy, ux, 0); dR/du_a analytic
    kmat = np.zeros((3, 3))
    kmat[0, 2] = u0
    kmat[1, 2] = u1
    kmat[2, 0] = -u0
    kmat[2, 1] = -u1
    k2 = np.zeros((3, 3))
    k2[0, 0] = -u0 * u0
    k2[0, 1] = -u0 * u1
    k2[1, 0] = -u0 * u1
    k2[1, 1] = -u1 * u1
    k2[2, 2] = -(u0 * u0 + u1 * u1)
    rot = np.empty((3, 3))
    dr0 = np.empty((3, 3))
    dr1 = np.empty((3, 3))
    dk0 = np.zeros((3, 3))
    dk0[0, 2] = 1.0
    dk0[2, 0] = -1.0
    dk1 = np.zeros((3, 3))
    dk1[1, 2] = 1.0
    dk1[2, 1] = -1.0
    dk20 = np.zeros((3, 3))
    dk20[0, 0] = -2.0 * u0
    dk20[0, 1] = -u1
    dk20[1, 0] = -u1
    dk20[2, 2] = -2.0 * u0
    dk21 = np.zeros((3, 3))
    dk21[0, 1] = -u0
    dk21[1, 0] = -u0
    dk21[1, 1] = -2.0 * u1
    dk21[2, 2] = -2.0 * u1
    for i in range(3):
        for j in range(3):
            eye = 1.0 if i == j else 0.0
            rot[i, j] = eye + s0 * kmat[i, j] + c0 * k2[i, j]
            dr0[i, j] = (
                2.0 * u0 * s1 * kmat[i, j] + s0 * dk0[i, j] + 2.0 * u0 * c1 * k2[i, j]
            ) + c0 * dk20[i, j]
            dr1[i, j] = (
                2.0 * u1 * s1 * kmat[i, j] + s0 * dk1[i, j] + 2.0 * u1 * c1 * k2[i, j]
            ) + c0 * dk21[i, j]
    w0 = q[2]
    w1 = q[3]
    dw0 = v[2]
    dw1 = v[3]
    acc = np.empty(3)
    for i in range(3):
        d_rot0 = dr0[i, 0] * du0 + dr1[i, 0] * du1
        d_rot1 = dr0[i, 1] * du0 + dr1[i, 1] * du1
        dn0 = dr0[i, 0] * ddq[0] + dr1[i, 0] * ddq[1]
        dn1 = dr0[i, 1] * ddq[0] + dr1[i, 1] * ddq[1]
        acc[i] = (
            jac[i, 0] * ddq[0]
            + jac[i, 1] * ddq[1]
            + hdd[i]
            + rot[i, 0] * ddq[2]
            + rot[i, 1] * ddq[3]
            + 2.0 * (d_rot0 * dw0 + d_rot1 * dw1)
            + dn0 * w0
            + dn1 * w1
        )
    for j in range(3):
        spec = 0.0
        for i in range(3):
            spec += rot[i, j] * (acc[i] - gravity[i])
        out[j] = spec
    # omega_hat = R^T dR/dt
    oh = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            acc_ab = 0.0
            for i in range(3):
                acc_ab += rot[i, a] * (dr0[i, b] * du0 + dr1[i, b] * du1)
            oh[a, b] = acc_ab
    out[3] = 0.5 * (oh[2, 1] - oh[1, 2])
    out[4] = 0.5 * (oh[0, 2] - oh[2, 0])
    out[5] = 0.5 * (oh[1, 0] - oh[0, 1])
    for i in range(3):
        for a in range(2):
            out[6 + 2 * i + a] = jac[i, a]
        for j in range(3):
            out[12 + 3 * i + j] = rot[i, j]


@kernel
def backbone_points(
    u0: float,
    u1: float,
    w0: float,
    w1: float,
    fractions: FloatArray,
    delta: FloatArray,
    length_m: float,
    out: FloatArray,
) -> None:
    """Backbone sample points of ``Plant._points`` into ``out`` (M, 3) [m], base to tip.

    Paper eq. (1) with ``L -> s = f L`` (``kinematics.backbone_points``): ``xy = L f^2 C u``,
    ``z = L f S`` at ``x = f^2 |u|^2``, plus the flexible deflection ``delta(f) R(f u)[:, :2] w``
    with ``R = I + S K + C K^2`` (``kinematics.tip_rotation`` of ``f u``), bending vector
    ``u = (u0, u1)`` [rad], mode deflection ``w = (w0, w1)`` [m].
    """
    norm2 = u0 * u0 + u1 * u1
    for m in range(fractions.shape[0]):
        f = fractions[m]
        c0, _, _, s0, _, _ = shape_functions_at(f * f * norm2)
        a0 = f * u0
        a1 = f * u1
        d = delta[m]
        # columns 0 and 1 of R(f u), applied to the mode's deflection w
        bx = (1.0 - c0 * a0 * a0) * w0 - c0 * a0 * a1 * w1
        by = -c0 * a0 * a1 * w0 + (1.0 - c0 * a1 * a1) * w1
        bz = -s0 * (a0 * w0 + a1 * w1)
        lf = length_m * f
        out[m, 0] = lf * c0 * a0 + d * bx
        out[m, 1] = lf * c0 * a1 + d * by
        out[m, 2] = lf * s0 + d * bz


CHAIN_WORK_SIZE = 12  # dl (4), ddl (4), mean tip tension (4)


@kernel
def chain_forces(
    t: float,
    dt: float,
    ten_length: FloatArray,
    ten_length0: FloatArray,
    ten_velocity: FloatArray,
    tip_xmat: FloatArray,
    qpos: FloatArray,
    joint_qpos: NDArray[np.int64],
    bend_dof: NDArray[np.int64],
    torsion_dof: NDArray[np.int64],
    joint_stiffness: float,
    torsion_stiffness: float,
    joint_hardening_per_rad2: float,
    servos: FloatArray,
    consts: FloatArray,
    params: FloatArray,
    random_torque: FloatArray,
    noise0: float,
    noise1: float,
    impulses: FloatArray,
    windows: FloatArray,
    sinusoids: FloatArray,
    out: FloatArray,
    work: FloatArray,
    ctrl: FloatArray,
    qfrc: FloatArray,
    tip_xfrc: FloatArray,
) -> None:
    """The MuJoCo chain's applied forces for its next step ``[t, t + dt)`` (mujoco_plant.py).

    Servos and cables over ``dt`` (:func:`servo_substeps`) on the tendons' path changes
    ``dl = ten_length - ten_length0`` and rates; the mean tip tensions pull the tendons
    (``ctrl = -T``, tendon motors of gear 1). Into ``qfrc``, per ball joint with rotation
    vector ``r`` (from its quaternion at ``joint_qpos``): the backbone's hardening
    ``-k c |r_xy|^2 r_xy`` on the bending dofs (the chain's form of
    ``K(theta) = K (1 + c3 theta^2)``), the torsion's difference from the ball's spring
    ``-(k_t - k) r_z`` on the twist dof, and the random generalized torque on ``u`` (each
    joint takes the full torque: ``u = sum_j r_xy`` rotated, ``(Q0, Q1) -> (-Q1, Q0)``). Into
    ``tip_xfrc`` (6,) the scripted tip force (world frame, at the tip body). ``tip_xmat`` (9,)
    is the tip body's rotation, row-major.
    """
    dl = work[0:4]
    ddl = work[4:8]
    mean_tip = work[8:12]
    for i in range(4):
        dl[i] = ten_length[i] - ten_length0[i]
        ddl[i] = ten_velocity[i]
    theta = math.atan2(math.hypot(tip_xmat[2], tip_xmat[5]), tip_xmat[8])
    servo_substeps(dt, dl, ddl, theta, servos, consts, params, out, mean_tip)
    for i in range(4):
        ctrl[i] = -mean_tip[i]
    q0 = 0.0
    q1 = 0.0
    if consts[C_DIST_STD] > 0.0:
        _random_torque_step(random_torque, consts, dt, noise0, noise1)
        q0 = random_torque[0]
        q1 = random_torque[1]
    stiffness_scale = params[P_STIFFNESS]
    k_hard = joint_stiffness * stiffness_scale * joint_hardening_per_rad2
    k_twist = (torsion_stiffness - joint_stiffness) * stiffness_scale
    for j in range(joint_qpos.shape[0]):
        a = joint_qpos[j]
        qw = qpos[a]
        qx = qpos[a + 1]
        qy = qpos[a + 2]
        qz = qpos[a + 3]
        if qw < 0.0:  # the same rotation, the short way round
            qw, qx, qy, qz = -qw, -qx, -qy, -qz
        norm = math.sqrt(qx * qx + qy * qy + qz * qz)
        to_vector = 2.0 * math.atan2(norm, qw) / norm if norm > 1e-12 else 2.0
        rx = to_vector * qx
        ry = to_vector * qy
        rz = to_vector * qz
        tau = -k_hard * (rx * rx + ry * ry)
        qfrc[bend_dof[j, 0]] = tau * rx - q1
        qfrc[bend_dof[j, 1]] = tau * ry + q0
        qfrc[torsion_dof[j]] = -k_twist * rz
    if impulses.shape[0] + windows.shape[0] + sinusoids.shape[0] > 0:
        _tip_force(t, dt, impulses, windows, sinusoids, out)
    else:
        out[O_TIP_FORCE] = 0.0
        out[O_TIP_FORCE + 1] = 0.0
        out[O_TIP_FORCE + 2] = 0.0
    for i in range(3):
        tip_xfrc[i] = out[O_TIP_FORCE + i]
