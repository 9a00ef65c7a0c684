"""Rig parameters: the physical constants of the contiro rig, typed and validated.

The values live in ``config/rig.yaml`` under ``/**: ros__parameters: rig.*`` so that every node
loads the same file; this module reads that file (or a mapping of ROS parameters) into one frozen
dataclass. Every field carries its SI unit in its name. Out-of-range or missing values raise a
``ValueError`` that names the key, nothing is clamped.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import yaml

RIG_PREFIX = 'rig.'


@dataclass(frozen=True)
class FieldSpec:
    """How one rig field is typed, bounded and described (also used to declare ROS params)."""

    name: str
    kind: type  # float, int, str, or tuple (of float / int)
    minimum: float
    maximum: float
    description: str
    length: int = 0  # required length for tuple fields (0: any non-empty)
    item_kind: type = float
    choices: tuple[str, ...] = ()  # the allowed values of a str field


_PI = math.pi

RIG_FIELD_SPECS: tuple[FieldSpec, ...] = (
    FieldSpec('arm_length_m', float, 0.05, 5.0, 'backbone length L [m] (paper: 0.6)'),
    FieldSpec('disk_count', int, 1, 100, 'number of disks along the backbone (paper: 12)'),
    FieldSpec('disk_diameter_m', float, 1e-3, 0.5, 'disk diameter [m] (paper: 0.03)'),
    FieldSpec('disk_mass_kg', float, 1e-4, 10.0, 'mass of one disk [kg]'),
    FieldSpec('backbone_mass_kg', float, 0.0, 10.0, 'mass of the spring backbone [kg]'),
    FieldSpec('cable_hole_radius_m', float, 1e-3, 0.25, 'routing-hole radius r [m] (eq. 2-3)'),
    FieldSpec('cable_angles_rad', tuple, -2 * _PI, 2 * _PI, 'cable angles beta_i [rad]', length=4),
    FieldSpec('spring_axial_stiffness_n_per_m', float, 0.0, 1e6, 'backbone spring [N/m]'),
    FieldSpec('bending_stiffness_nm_per_rad', float, 1e-4, 1e3, 'CC bending stiffness [N m/rad]'),
    FieldSpec('bending_damping_nms_per_rad', float, 0.0, 1e2, 'bending damping [N m s/rad]'),
    FieldSpec('max_bending_rad', float, 0.01, _PI, 'bending limit |theta| [rad] (paper: pi/2)'),
    FieldSpec('payload_kg', float, 0.0, 5.0, 'tip payload [kg] (paper: 0-5 kg)'),
    FieldSpec('payload_max_kg', float, 0.0, 50.0, 'largest rated payload [kg] (paper: 5)'),
    FieldSpec('gravity_m_s2', tuple, -20.0, 20.0, 'gravity in the world frame [m/s^2]', length=3),
    FieldSpec('flex_mode_frequency_hz', float, 0.1, 200.0, 'first flexible mode [Hz] (plant)'),
    FieldSpec('flex_mode_damping_ratio', float, 0.0, 1.0, 'first flexible mode damping [-]'),
    FieldSpec('pulley_radius_m', float, 1e-3, 0.2, 'servo cable-pulley radius [m]'),
    FieldSpec('cable_pretension_n', float, 0.0, 1e3, 'minimum cable tension kept [N]'),
    FieldSpec('cable_stiffness_n_per_m', float, 1.0, 1e8, 'axial stiffness of one cable [N/m]'),
    FieldSpec('cable_friction_coefficient', float, 0.0, 1.0, 'cable-hole friction coefficient'),
    FieldSpec('servo_count', int, 4, 4, 'number of servos / cables (the rig has 4)'),
    FieldSpec('servo_ids', tuple, 0, 252, 'Dynamixel IDs of servos 0..3', length=4, item_kind=int),
    FieldSpec('servo_torque_limit_nm', float, 0.01, 20.0, 'servo torque limit [N m] (paper: 6)'),
    FieldSpec(
        'servo_actuation',
        str,
        0.0,
        0.0,
        'what /servo/command sets: position (goal angle, rad) or torque (goal effort, N m); the '
        'controller and the bridge both read it',
        choices=('position', 'torque'),
    ),
    FieldSpec('servo_resolution_rad', float, 1e-6, 0.1, 'servo position step [rad] (0.088 deg)'),
    FieldSpec('servo_response_time_s', float, 1e-4, 1.0, 'servo response time [s] (<= 10 ms)'),
    FieldSpec('servo_max_speed_rad_s', float, 0.1, 100.0, 'servo no-load speed [rad/s]'),
    FieldSpec('sonar_min_range_m', float, 0.0, 10.0, 'HC-SR04 minimum range [m]'),
    FieldSpec('sonar_max_range_m', float, 0.01, 20.0, 'HC-SR04 maximum range [m]'),
    FieldSpec('sonar_accuracy_m', float, 0.0, 0.1, 'HC-SR04 accuracy (1 sigma) [m]'),
    FieldSpec('sonar_field_of_view_rad', float, 0.0, _PI, 'HC-SR04 beam angle [rad]'),
    FieldSpec('sonar_cycle_s', float, 0.01, 1.0, 'HC-SR04 measurement cycle [s]'),
    FieldSpec('imu_rate_hz', float, 1.0, 1000.0, 'GY-95T output rate [Hz]'),
    FieldSpec('imu_gyro_accuracy_rad_s', float, 0.0, 1.0, 'gyro accuracy (1 sigma) [rad/s]'),
    FieldSpec('imu_accel_accuracy_m_s2', float, 0.0, 10.0, 'accel accuracy (1 sigma) [m/s^2]'),
    FieldSpec('encoder_bits', int, 8, 24, 'absolute encoder resolution [bit]'),
    FieldSpec('control_rate_hz', float, 1.0, 2000.0, 'controller rate [Hz] (paper: 100)'),
    FieldSpec('mpc_horizon_steps', int, 1, 500, 'STO-MPC horizon N (paper: 10)'),
    FieldSpec('mpc_step_s', float, 1e-3, 1.0, 'STO-MPC step dt [s] (paper: 0.05)'),
    FieldSpec('ritsmc_sliding_gain', float, 0.0, 1e4, 'RITSMC sliding gain (paper: 5.0)'),
    FieldSpec('ado_observer_gain', float, 0.0, 1e4, 'ADO observer gain G (paper: 10)'),
    FieldSpec('static_obstacle_diameter_m', float, 1e-3, 1.0, 'static obstacle diameter [m]'),
    FieldSpec('slider_max_speed_m_s', float, 0.0, 10.0, 'dynamic obstacle max speed [m/s]'),
    FieldSpec('slider_accuracy_m', float, 0.0, 0.1, 'slider positioning accuracy [m]'),
    FieldSpec('workspace_min_m', tuple, -10.0, 10.0, 'workspace lower corner [m]', length=3),
    FieldSpec('workspace_max_m', tuple, -10.0, 10.0, 'workspace upper corner [m]', length=3),
)

_SPECS_BY_NAME = {spec.name: spec for spec in RIG_FIELD_SPECS}


@dataclass(frozen=True)
class RigParameters:
    """The rig's constants in SI units; see config/rig.yaml for the value of each and its source."""

    arm_length_m: float
    disk_count: int
    disk_diameter_m: float
    disk_mass_kg: float
    backbone_mass_kg: float
    cable_hole_radius_m: float
    cable_angles_rad: tuple[float, ...]
    spring_axial_stiffness_n_per_m: float
    bending_stiffness_nm_per_rad: float
    bending_damping_nms_per_rad: float
    max_bending_rad: float
    payload_kg: float
    payload_max_kg: float
    gravity_m_s2: tuple[float, ...]
    flex_mode_frequency_hz: float
    flex_mode_damping_ratio: float
    pulley_radius_m: float
    cable_pretension_n: float
    cable_stiffness_n_per_m: float
    cable_friction_coefficient: float
    servo_count: int
    servo_ids: tuple[int, ...]
    servo_torque_limit_nm: float
    servo_actuation: str
    servo_resolution_rad: float
    servo_response_time_s: float
    servo_max_speed_rad_s: float
    sonar_min_range_m: float
    sonar_max_range_m: float
    sonar_accuracy_m: float
    sonar_field_of_view_rad: float
    sonar_cycle_s: float
    imu_rate_hz: float
    imu_gyro_accuracy_rad_s: float
    imu_accel_accuracy_m_s2: float
    encoder_bits: int
    control_rate_hz: float
    mpc_horizon_steps: int
    mpc_step_s: float
    ritsmc_sliding_gain: float
    ado_observer_gain: float
    static_obstacle_diameter_m: float
    slider_max_speed_m_s: float
    slider_accuracy_m: float
    workspace_min_m: tuple[float, ...]
    workspace_max_m: tuple[float, ...]

    def __post_init__(self) -> None:
        for spec in RIG_FIELD_SPECS:
            _check_field(spec, getattr(self, spec.name))
        if self.payload_kg > self.payload_max_kg:
            raise ValueError(
                f'rig.payload_kg = {self.payload_kg} exceeds rig.payload_max_kg = '
                f'{self.payload_max_kg}'
            )
        if self.sonar_min_range_m >= self.sonar_max_range_m:
            raise ValueError('rig.sonar_min_range_m must be below rig.sonar_max_range_m')
        for axis, (lo, hi) in enumerate(
            zip(self.workspace_min_m, self.workspace_max_m, strict=True)
        ):
            if lo >= hi:
                raise ValueError(f'rig.workspace_min_m[{axis}] must be below workspace_max_m')
        if len(set(self.servo_ids)) != len(self.servo_ids):
            raise ValueError(f'rig.servo_ids must be distinct, got {self.servo_ids}')

    @property
    def total_disk_mass_kg(self) -> float:
        """Mass lumped on the disks: the disks plus the backbone spread evenly [kg]."""
        return self.disk_count * self.disk_mass_kg + self.backbone_mass_kg

    @property
    def cable_max_tension_n(self) -> float:
        """Largest cable tension the servos can hold: torque limit over pulley radius [N]."""
        return self.servo_torque_limit_nm / self.pulley_radius_m

    @property
    def control_period_s(self) -> float:
        """Controller period [s]."""
        return 1.0 / self.control_rate_hz

    @property
    def encoder_counts_per_rev(self) -> int:
        """Absolute encoder counts per revolution."""
        return 1 << self.encoder_bits

    def to_mapping(self) -> dict[str, Any]:
        """The parameters as plain ``{name: value}`` (tuples become lists), e.g. for YAML."""
        return {
            f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
            for f in fields(self)
        }


def _check_field(spec: FieldSpec, value: object) -> None:
    key = RIG_PREFIX + spec.name
    values: tuple[object, ...]
    if spec.kind is str:
        if not isinstance(value, str) or value not in spec.choices:
            raise ValueError(f'{key} must be one of {", ".join(spec.choices)}, got {value!r}')
        return
    if spec.kind is tuple:
        if not isinstance(value, tuple) or not value:
            raise ValueError(f'{key} must be a non-empty list, got {value!r}')
        if spec.length and len(value) != spec.length:
            raise ValueError(f'{key} must have {spec.length} entries, got {len(value)}')
        values = value
    else:
        values = (value,)
    for item in values:
        want = spec.item_kind if spec.kind is tuple else spec.kind
        if want is int and (not isinstance(item, int) or isinstance(item, bool)):
            raise ValueError(f'{key} must be an integer, got {item!r}')
        if not isinstance(item, int | float) or isinstance(item, bool):
            raise ValueError(f'{key} must be a number, got {item!r}')
        if not math.isfinite(item):
            raise ValueError(f'{key} must be finite, got {item!r}')
        if not spec.minimum <= item <= spec.maximum:
            raise ValueError(
                f'{key} = {item!r} is outside the allowed range '
                f'[{spec.minimum}, {spec.maximum}] ({spec.description})'
            )


def _coerce(spec: FieldSpec, raw: object) -> object:
    key = RIG_PREFIX + spec.name
    if spec.kind is tuple:
        if not isinstance(raw, list | tuple):
            raise ValueError(f'{key} must be a list, got {raw!r}')
        if spec.item_kind is float:
            return tuple(
                float(x) if isinstance(x, int) and not isinstance(x, bool) else x for x in raw
            )
        return tuple(raw)
    if spec.kind is float and isinstance(raw, int) and not isinstance(raw, bool):
        return float(raw)
    return raw


def rig_from_mapping(mapping: Mapping[str, Any]) -> RigParameters:
    """Build rig parameters from ``{'rig.name': value}`` or ``{'name': value}`` entries.

    Unknown keys are ignored (a node's own parameters may share the mapping); a missing key
    raises ``ValueError`` naming it.
    """
    flat = {k.removeprefix(RIG_PREFIX): v for k, v in mapping.items()}
    missing = [spec.name for spec in RIG_FIELD_SPECS if spec.name not in flat]
    if missing:
        raise ValueError('missing rig parameter(s): ' + ', '.join(RIG_PREFIX + m for m in missing))
    values = {spec.name: _coerce(spec, flat[spec.name]) for spec in RIG_FIELD_SPECS}
    return RigParameters(**values)  # type: ignore[arg-type]


def default_rig_path() -> Path:
    """Where config/rig.yaml is: $CONTIRO_CONFIG_DIR, the source tree, or the installed share
    of contiro_bringup (with the node YAMLs and graphs beside it), else of this package (a
    workspace built without bringup)."""
    env = os.environ.get('CONTIRO_CONFIG_DIR')
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[3] / 'config')
    for package in ('contiro_bringup', 'contiro_model'):
        try:
            from ament_index_python.packages import get_package_share_directory

            candidates.append(Path(get_package_share_directory(package)) / 'config')
        except Exception:  # no ament index, or that package is not installed
            continue
    for directory in candidates:
        if (directory / 'rig.yaml').is_file():
            return directory / 'rig.yaml'
    raise FileNotFoundError('config/rig.yaml not found (set CONTIRO_CONFIG_DIR)')


def read_ros_params_yaml(path: str | Path) -> dict[str, Any]:
    """Flatten a ROS 2 params YAML (``<node or /**>: ros__parameters: {...}``) to dotted keys."""
    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    if not isinstance(document, dict):
        raise ValueError(f'{path}: not a ROS parameters file')
    flat: dict[str, Any] = {}

    def walk(prefix: str, node: Mapping[str, Any]) -> None:
        for key, value in node.items():
            name = f'{prefix}{key}'
            if isinstance(value, dict):
                walk(name + '.', value)
            else:
                flat[name] = value

    for section in document.values():
        if isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict):
            walk('', section['ros__parameters'])
    return flat


def load_rig(path: str | Path | None = None) -> RigParameters:
    """Load and validate the rig parameters from a params YAML (default: config/rig.yaml)."""
    source = Path(path) if path is not None else default_rig_path()
    flat = read_ros_params_yaml(source)
    try:
        return rig_from_mapping({k: v for k, v in flat.items() if k.startswith(RIG_PREFIX)})
    except ValueError as error:
        raise ValueError(f'{source}: {error}') from None
