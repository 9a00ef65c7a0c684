"""Planner factory: one entry point for the replanner node (ROS-free).

``make_planner('sto_mpc' | 'go_mpc' | 'apf_mpc', rig, **params)`` builds the planner with its
config dataclass from keyword parameters (unknown names raise ``ValueError``). All three satisfy
the :class:`~contiro_planner.problem.Planner` protocol:
``plan(t_s, u, du, reference, obstacles) -> Plan`` and ``reset()``.
"""

from __future__ import annotations

from collections.abc import Mapping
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
    'planner_parameters',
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


def planner_parameters(kind: str, p: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`make_planner` keywords for ``kind`` from replanner parameters ``p``
    (config/replanner.yaml's names: ``confidence``, ``safety_distance_m``, ``horizon_steps``
    (0 = the default), ``samples``, ``seed``, ...). The replanner node and the ROS-free
    pipeline of the reproduction both build their planner from it."""
    params: dict[str, Any] = {
        'confidence': p['confidence'],
        'safety_distance_m': p['safety_distance_m'],
        'tip_accel_limit_m_s2': p['tip_accel_limit_m_s2'],
    }
    if p['joint_speed_limit_rad_s'] > 0.0:
        params['joint_speed_limit_rad_s'] = p['joint_speed_limit_rad_s']
    if p['horizon_steps'] > 0:
        params['horizon_steps'] = p['horizon_steps']
    if p['step_s'] > 0.0:
        params['step_s'] = p['step_s']
    if kind == 'sto_mpc':
        params.update(
            num_samples=p['samples'], seed=p['seed'], noise_std_rad_s2=p['noise_std_rad_s2']
        )
    elif 'nlp_solver' in p:
        params['solver'] = p['nlp_solver']
    return params
