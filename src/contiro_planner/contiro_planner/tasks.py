"""The task reference (the paper's O or V path) from flat parameters, shared by the replanner
node and the run report so both always mean the same path."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_model import kinematics
from contiro_model.references import (
    BlendedReference,
    TipPathReference,
    o_trajectory,
    v_trajectory,
)
from contiro_model.rig import RigParameters, default_rig_path, read_ros_params_yaml

FloatArray = NDArray[np.float64]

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


class _Sampled(Protocol):
    @property
    def duration_s(self) -> float: ...

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]: ...


class ShiftedReference:
    """A reference started at ``start_s`` on some clock: ``sample(t) = reference(t - start_s)``."""

    def __init__(self, reference: _Sampled, start_s: float) -> None:
        self.reference = reference
        self.start_s = float(start_s)

    @property
    def duration_s(self) -> float:
        return self.reference.duration_s

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self.reference.sample(np.asarray(t_s, dtype=np.float64) - self.start_s)


class TimedPathReference:
    """A reference from a timed tip path (e.g. a nav_msgs/Path with stamps), through IK.

    ``times_s`` (T,) strictly increasing, ``tip_xyz_m`` (T, 3). u(t) is linear between the
    inverse-kinematics solutions of the samples; du and ddu are central differences of that
    (held at the ends). Raises ValueError for non-finite, non-increasing or unreachable input.
    """

    def __init__(self, times_s: ArrayLike, tip_xyz_m: ArrayLike, rig: RigParameters) -> None:
        t = np.asarray(times_s, dtype=np.float64)
        tips = np.asarray(tip_xyz_m, dtype=np.float64)
        if t.ndim != 1 or t.size < 2 or tips.shape != (t.size, 3):
            raise ValueError('a path reference needs >= 2 stamped points (times (T,), tips (T, 3))')
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(tips))):
            raise ValueError('path reference: non-finite time or position')
        if np.any(np.diff(t) <= 0.0):
            raise ValueError('path reference: stamps must be strictly increasing')
        lo, hi = np.asarray(rig.workspace_min_m), np.asarray(rig.workspace_max_m)
        outside = np.any((tips < lo) | (tips > hi), axis=1)
        if outside.any():
            raise ValueError(
                f'path reference: point {int(np.argmax(outside))} leaves the workspace'
            )
        self._t = t - t[0]
        self._u = kinematics.inverse_kinematics(tips, rig.arm_length_m, rig.max_bending_rad)
        self._du = np.gradient(self._u, self._t, axis=0)
        self._ddu = np.gradient(self._du, self._t, axis=0)
        self._length_m = rig.arm_length_m

    @property
    def duration_s(self) -> float:
        return float(self._t[-1])

    def _interp(self, values: FloatArray, t_s: ArrayLike) -> FloatArray:
        t = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self._t[-1])
        out = np.stack([np.interp(t, self._t, values[:, k]) for k in range(2)], axis=-1)
        return np.asarray(out, dtype=np.float64)

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self._interp(self._u, t_s), self._interp(self._du, t_s), self._interp(self._ddu, t_s)

    def tip(self, t_s: ArrayLike) -> FloatArray:
        return kinematics.tip_position(self._interp(self._u, t_s), self._length_m)


class _SeenFrom:
    """``reference`` (on the node's clock) seen from ``origin_s``: ``sample(tau)`` is
    ``reference.sample(origin_s + tau)``; the tip by forward kinematics (paper eq. (1))."""

    def __init__(self, reference: _Sampled, origin_s: float, rig: RigParameters) -> None:
        self._reference = reference
        self._origin_s = float(origin_s)
        self._arm_length_m = rig.arm_length_m

    @property
    def duration_s(self) -> float:
        return math.inf

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self._reference.sample(np.asarray(t_s, dtype=np.float64) + self._origin_s)

    def tip(self, t_s: ArrayLike) -> FloatArray:
        u, _, _ = self.sample(t_s)
        return np.asarray(kinematics.tip_position(u, self._arm_length_m), dtype=np.float64)


def rejoin_reference(
    reference: _Sampled,
    u_start: ArrayLike,
    start_s: float,
    blend_s: float,
    rig: RigParameters,
) -> ShiftedReference:
    """Re-approach ``reference`` (a reference on the node's clock) from the pose ``u_start``
    [rad], at rest at ``start_s`` [s], over ``blend_s`` [s] at the task's present phase.

    After the planner lost its state input long enough for the controller to stop, the limp arm
    has sprung back while the task moved on. Planning straight at the task's present point then
    asks a catch-up the plans' tracker overshoots (measured: the arm swung to 1.24 rad bending on
    a 0.70 rad O path after an observer restart). This is the start-up approach again
    (:class:`~contiro_model.references.BlendedReference`, min-jerk weight): ``u(start_s) =
    u_start`` with ``du = ddu = 0`` there, and ``reference`` itself from ``start_s + blend_s`` on.
    Raises ValueError if the blend leaves the rig's workspace or servo speed limits."""
    blended = BlendedReference(u_start, _SeenFrom(reference, start_s, rig), blend_s, rig)
    return ShiftedReference(blended, start_s)
