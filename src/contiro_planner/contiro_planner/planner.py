"""Planner factory: one entry point for the replanner node (ROS-free).

``make_planner('sto_mpc' | 'go_mpc' | 'apf_mpc', rig, **params)`` builds the planner with its
config dataclass from keyword parameters (unknown names raise ``ValueError``). All three satisfy
the :class:`~contiro_planner.problem.Planner` protocol:
``plan(t_s, u, du, reference, obstacles) -> Plan`` and ``reset()``.
"""

from __future__ import annotations

from typing import Any

from contiro_model.rig import RigParameters
from contiro_planner.problem import (
    ObstaclePrediction,
    Plan,
    Planner,
    PlannerConfig,
    PlanStats,
    config_value_error,
)

__all__ = [
    'PLANNER_KINDS',
    'ObstaclePrediction',
    'Plan',
    'PlanStats',
    'Planner',
    'PlannerConfig',
    'make_planner',
]

PLANNER_KINDS = ('sto_mpc', 'go_mpc', 'apf_mpc')


def make_planner(kind: str, rig: RigParameters | None = None, **params: Any) -> Planner:
    """Build a planner of ``kind`` for ``rig`` (default: config/rig.yaml) from ``params``.

    ``params`` are fields of :class:`~contiro_planner.sto_mpc.StoMpcConfig`,
    :class:`~contiro_planner.go_mpc.GoMpcConfig` or :class:`~contiro_planner.apf_mpc.ApfMpcConfig`
    (shared ones from :class:`PlannerConfig`). ``ValueError`` for an unknown kind or parameter.
    """
    if kind == 'sto_mpc':
        from contiro_planner.sto_mpc import StoMpc, StoMpcConfig

        config_value_error(StoMpcConfig, params)
        return StoMpc(StoMpcConfig(**params), rig)
    if kind == 'go_mpc':
        from contiro_planner.go_mpc import GoMpc, GoMpcConfig

        config_value_error(GoMpcConfig, params)
        return GoMpc(GoMpcConfig(**params), rig)
    if kind == 'apf_mpc':
        from contiro_planner.apf_mpc import ApfMpc, ApfMpcConfig

        config_value_error(ApfMpcConfig, params)
        return ApfMpc(ApfMpcConfig(**params), rig)
    raise ValueError(f'unknown planner kind {kind!r}; expected one of {PLANNER_KINDS}')
