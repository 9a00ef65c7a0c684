"""The task reference (the paper's O or V path) from flat parameters, shared by the replanner
node and the run report so both always mean the same path."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from contiro_model.references import TipPathReference, o_trajectory, v_trajectory
from contiro_model.rig import RigParameters, default_rig_path, read_ros_params_yaml

# Parameter name (under the replanner's ``task.``) -> default.
TASK_DEFAULTS: dict[str, Any] = {
    'task.kind': 'o',  # o | v
    'task.o_radius_m': 0.2,
    'task.o_period_s': 20.0,
    'task.o_centre_xy_m': [0.0, 0.0],
    'task.o_revolutions': 1.0,
    'task.v_start_xy_m': [-0.15, 0.15],
    'task.v_vertex_xy_m': [0.0, -0.1],
    'task.v_end_xy_m': [0.15, 0.15],
    'task.v_leg_duration_s': 5.0,
}


def task_reference(values: Mapping[str, Any], rig: RigParameters) -> TipPathReference:
    """Build the task path from ``task.*`` values (missing keys take TASK_DEFAULTS)."""
    v = {**TASK_DEFAULTS, **{k: values[k] for k in values if k.startswith('task.')}}
    kind = v['task.kind']
    if kind == 'o':
        return o_trajectory(
            float(v['task.o_radius_m']),
            float(v['task.o_period_s']),
            centre_xy_m=tuple(v['task.o_centre_xy_m']),
            revolutions=float(v['task.o_revolutions']),
            rig=rig,
        )
    if kind == 'v':
        return v_trajectory(
            tuple(v['task.v_start_xy_m']),
            tuple(v['task.v_vertex_xy_m']),
            tuple(v['task.v_end_xy_m']),
            leg_duration_s=float(v['task.v_leg_duration_s']),
            rig=rig,
        )
    raise ValueError(f'task.kind must be o or v, got {kind!r}')


def task_reference_from_yaml(
    rig: RigParameters, path: str | Path | None = None
) -> TipPathReference:
    """The task path of config/replanner.yaml (or another replanner params file)."""
    source = Path(path) if path is not None else default_rig_path().parent / 'replanner.yaml'
    values = read_ros_params_yaml(source) if source.is_file() else {}
    return task_reference(values, rig)
