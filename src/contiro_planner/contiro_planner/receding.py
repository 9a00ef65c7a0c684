"""Receding-horizon bookkeeping around a planner (ROS-free): cutting a plan to the current time,
choosing the state a new plan starts from, and turning vertical posts into the spheres the
planners' collision model uses. The replanner node calls these once per cycle."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from contiro_planner.problem import ObstaclePrediction, Plan

FloatArray = NDArray[np.float64]


def shift_plan(
    plan: Plan, now_s: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
    """``plan`` from ``now_s`` on, starting with its state at ``now_s`` (constant acceleration
    between knots, as planned): (times, u, du, ddu), or None when less than one step is left."""
    times = plan.times_s
    k = int(np.searchsorted(times, now_s, side='right')) - 1
    if k < 0 or k >= len(times) - 1:
        return None
    tau = now_s - times[k]
    u_now = plan.u[k] + plan.du[k] * tau + 0.5 * plan.ddu[k] * tau * tau
    du_now = plan.du[k] + plan.ddu[k] * tau
    return (
        np.concatenate([[now_s], times[k + 1 :]]),
        np.vstack([u_now, plan.u[k + 1 :]]),
        np.vstack([du_now, plan.du[k + 1 :]]),
        np.vstack([plan.ddu[k], plan.ddu[k + 1 :]]),
    )


def plan_start(
    previous: Plan | None,
    now_s: float,
    u_now: FloatArray,
    du_now: FloatArray,
    anchor_tolerance_rad: float,
) -> tuple[FloatArray, FloatArray, bool]:
    """The state a new plan starts from, and whether it is the previous plan's.

    The previous plan at ``now_s`` while the measured state (already brought to ``now_s``) is
    within ``anchor_tolerance_rad`` of it, else the measured state. Re-anchoring every plan on
    the measurement closes a second loop around the controller through the planner: the
    measurement's age then delays the reference itself, and each plan starts at zero tracking
    error, so the controller's integral and disturbance terms never see the error.
    ``anchor_tolerance_rad`` = 0 always re-anchors.
    """
    if anchor_tolerance_rad > 0.0 and previous is not None:
        shifted = shift_plan(previous, now_s)
        if shifted is not None and float(np.linalg.norm(shifted[1][0] - u_now)) <= (
            anchor_tolerance_rad
        ):
            return shifted[1][0], shifted[2][0], True
    return u_now, du_now, False


def cylinder_as_spheres(
    obstacle: ObstaclePrediction, tip_z_m: float, height_m: float
) -> list[ObstaclePrediction]:
    """Two spheres standing in for a vertical cylinder reported at its axis foot.

    They sit on the axis at the heights of the arm's upper end (the tip's height and 40 mm
    below, the part of a constant-curvature arm farthest out), clamped to the cylinder, with
    radius ``sqrt(r^2 + (20 mm)^2)`` so that they cover the cylinder between them. One sphere at
    the foot would hide the post from the arm, whose tip passes it ~0.55 m higher.
    """
    radius = math.hypot(obstacle.radius_m, 0.02)
    base = float(obstacle.position_m[2])
    spheres = []
    for k, dz in enumerate((0.0, 0.04)):
        z = min(max(tip_z_m - dz, base), base + height_m)
        position = obstacle.position_m.copy()
        position[2] = z
        velocity = obstacle.velocity_m_s.copy()
        velocity[2] = 0.0
        # derived from a validated obstacle: no second validation every cycle
        spheres.append(
            ObstaclePrediction.derived(
                obstacle, position, velocity, radius, f'{obstacle.obstacle_id}#{k}'
            )
        )
    return spheres
