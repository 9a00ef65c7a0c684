"""Shared fixtures of the planner tests: rig, the paper's O path, closed-loop simulation."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from contiro_model import kinematics, references
from contiro_model.rig import RigParameters, load_rig
from contiro_planner.problem import ObstaclePrediction, Plan, Planner, TabulatedReference

DENSE = np.linspace(0.0, 1.0, 61)


@pytest.fixture(scope='session')
def rig() -> RigParameters:
    return load_rig()


@pytest.fixture(scope='session')
def o_path(rig: RigParameters) -> TabulatedReference:
    """The paper's O path (radius 0.2 m, 20 s), tabulated so that sampling is cheap."""
    return TabulatedReference(references.o_trajectory(rig=rig), 0.0, 20.0, 0.01)


@dataclass
class Step:
    t_s: float
    plan: Plan
    u: np.ndarray
    true_slack_m: float  # dense-backbone clearance minus the required safety distance
    true_clearance_m: float  # dense-backbone surface clearance (disk radius)
    tip_error_m: float


ObstacleFn = Callable[[float], Sequence[ObstaclePrediction]]


def dense_clearance(
    u: np.ndarray,
    obstacles: Sequence[ObstaclePrediction],
    t_s: float,
    rig: RigParameters,
    z: float,
) -> tuple[float, float]:
    """(surface clearance, clearance minus d_safe + z sigma) of the dense backbone at t_s."""
    pts = kinematics.backbone_points(u, DENSE, rig.arm_length_m)
    clear, slack = np.inf, np.inf
    for o in obstacles:
        c, cov = o.predict(np.array([t_s]))
        d = float(np.min(np.linalg.norm(pts - c[0], axis=-1))) - o.radius_m
        d -= 0.5 * rig.disk_diameter_m
        sigma = float(np.sqrt(np.linalg.eigvalsh(cov[0])[-1]))
        clear = min(clear, d)
        slack = min(slack, d - 0.01 - z * sigma)
    return clear, slack


def closed_loop(
    planner: Planner,
    reference: TabulatedReference,
    obstacles: ObstacleFn,
    t_end_s: float,
    rig: RigParameters,
    z: float = 1.6448536269514722,
) -> list[Step]:
    """Nominal double integrator with perfect tracking of each plan's first step."""
    u, du, _ = reference.sample(np.array(0.0))
    dt = planner.step_s
    log = []
    for i in range(round(t_end_s / dt)):
        t = i * dt
        plan = planner.plan(t, u, du, reference, obstacles(t))
        u, du = plan.u[1].copy(), plan.du[1].copy()
        clear, slack = dense_clearance(u, obstacles(t + dt), t + dt, rig, z)
        u_ref, _, _ = reference.sample(np.array(t + dt))
        err = float(
            np.linalg.norm(
                kinematics.tip_position(u, rig.arm_length_m)
                - kinematics.tip_position(u_ref, rig.arm_length_m)
            )
        )
        log.append(Step(t + dt, plan, u, slack, clear, err))
    return log


def path_point(reference: TabulatedReference, t_s: float, rig: RigParameters) -> np.ndarray:
    u, _, _ = reference.sample(np.array(t_s))
    return kinematics.tip_position(u, rig.arm_length_m)


@dataclass(frozen=True)
class PlannerSim:
    """The helpers above, handed to the tests as a fixture (conftest is not importable)."""

    closed_loop: Callable[..., list[Step]] = closed_loop
    path_point: Callable[..., np.ndarray] = path_point
    dense_clearance: Callable[..., tuple[float, float]] = dense_clearance


@pytest.fixture(scope='session')
def sim() -> PlannerSim:
    return PlannerSim()
