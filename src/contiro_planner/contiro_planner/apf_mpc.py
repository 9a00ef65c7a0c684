"""APF-MPC baseline: artificial potential fields turned into MPC cost and constraints (IPOPT).

The paper's third planner combines an artificial potential field (Khatib 1986) with MPC. Here
the potential-field terms replace the probabilistic obstacle handling of STO-MPC / GO-MPC in the
same NLP (same rollout model, horizon, tracking weights and limits, built once with CasADi and
re-solved with IPOPT, see :mod:`contiro_planner.go_mpc`):

* attractive potential ``U_att = 1/2 k_att |p_tip - p_tip,ref|^2`` per knot (on top of the
  shared tracking terms, it is the "goal" pull of the field);
* repulsive potential ``U_rep = 1/2 k_rep (1/rho - 1/rho_0)^2`` for ``rho < rho_0``, with
  ``rho`` the surface clearance of every covering sphere of the backbone to every obstacle at
  its predicted position (paper eq. (9));
* hard constraint ``rho >= d_safe`` (the geometric safety distance, *without* the Gaussian
  uncertainty margin: the potential field has no notion of the obstacle covariance).

No paper eq. (10)-(11) term: the repulsive potential plays its role.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca

from contiro_model.rig import RigParameters
from contiro_planner.go_mpc import CasadiMpc, GoMpcConfig
from contiro_planner.problem import FloatArray, ProblemContext

__all__ = ['ApfMpc', 'ApfMpcConfig']


@dataclass(frozen=True)
class ApfMpcConfig(GoMpcConfig):
    """APF-MPC settings: potential-field gains on top of :class:`GoMpcConfig`."""

    attractive_gain_per_m2: float = 1.0e3  # k_att
    repulsive_gain_m2: float = 2.0e-3  # k_rep
    repulsive_range_m: float = 0.08  # rho_0 (surface clearance where the field starts)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.repulsive_range_m <= self.safety_distance_m:
            raise ValueError('repulsive_range_m must exceed safety_distance_m')


class ApfMpc(CasadiMpc):
    """APF-MPC: potential-field obstacle terms in the shared NLP (IPOPT)."""

    name = 'apf_mpc'
    obstacle_mode = 'apf'
    config: ApfMpcConfig

    def __init__(self, config: ApfMpcConfig | None = None, rig: RigParameters | None = None):
        super().__init__(config or ApfMpcConfig(), rig)

    def _obstacle_cost(self, clearance: Any, active: Any) -> Any:
        cfg = self.config
        rho = ca.fmax(clearance, 1e-3)
        excess = ca.fmax(1.0 / rho - 1.0 / cfg.repulsive_range_m, 0.0)
        return active * 0.5 * cfg.repulsive_gain_m2 * excess**2

    def _extra_tip_cost(self, tip: Any, tip_ref: Any) -> Any:
        return 0.5 * self.config.attractive_gain_per_m2 * ca.sumsqr(tip - tip_ref)

    def _required_distance(self, ctx: ProblemContext) -> FloatArray:
        """Centre distance (N, J): r_o + R_sphere + d_safe (no uncertainty margin)."""
        n = self.horizon_steps
        out: FloatArray = ctx.base_margin[None, :].repeat(n, axis=0)
        return out

    def _feasible(self, ctx: ProblemContext, min_margin_m: float, min_clear_m: float) -> bool:
        tol = self.config.constraint_tolerance_m
        return min_clear_m >= self.config.safety_distance_m - tol
