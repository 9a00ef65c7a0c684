"""Plant simulation of the contiro rig ("truth model" of the mock hardware), ROS-free.

Deliberately richer than the controllers' nominal model (``contiro_model.dynamics``, paper
eq. (4)-(8)); the difference is the systematic error ``X`` of paper eq. (7). See
docs/mock_hardware.md for the derivation, the parameters and the validation.

Arm (generalized coordinates ``q = [u, w]``, 4 DOF)
    ``u`` (2,) is the constant-curvature bending vector (paper eq. (1), contract coordinates),
    ``w`` (2,) [m] the first flexible bending mode in each bending plane: disk ``j`` at
    ``s_j`` sits at ``p_CC(u, s_j) + delta(s_j) N_j(u) w`` with ``N_j`` the x/y axes of the CC
    backbone frame at ``s_j`` and the guided-beam shape ``delta(s) = (1 - cos(pi s / L)) / 2``
    (``delta(L) = 1``: ``w`` is the tip deflection). Its curvature deviation integrates to
    zero, so the mode leaves the tip orientation and the cable lengths (paper eq. (3))
    unchanged: the cables cannot see or drive it, it is excited only through the inertial
    coupling with the CC motion (base excitation) and by gravity and tip forces. The point
    masses (12 disks + backbone share, payload at the tip) give the coupled mass matrix
    ``M(u) = sum m_j Jq_j^T Jq_j``, ``Jq_j = [dp_j/du, delta_j N_j]``, and
    ``M ddq + sum m_j Jq_j^T (d2p_j/du2 [du, du]) = Q`` with
    ``Q = gravity - K(theta) u - D du + cable force + tip force + bending stop`` (u rows) and
    ``- k_w w - c_w dw`` (w rows); ``k_w = (2 pi f)^2 m_w``, ``c_w = 2 zeta (2 pi f) m_w`` with
    ``m_w`` the modal mass at the configured payload, so ``f`` and ``zeta`` are the mode's
    frequency and damping with the CC motion held. O(w) terms in the Jacobian and the
    velocity products of the modal part are neglected (linear elastic coordinates).
    ``K(theta) = K (1 + c3 theta^2)`` (hardening), mechanical stop at ``rig.max_bending_rad``.

    The u-dependent sums are tabulated once on a grid of ``u`` with the contiro_model
    kinematics (bilinear interpolation, relative error ~1e-4 at the default 0.04 rad step;
    the kinematics calls cost ~0.2 ms and would not fit a 1 kHz step budget).

Cables (4, pull only)
    stretch ``e_i = r_p q_i + dl_i(u) + e_0`` (``dl = A u``, paper eq. (3)),
    ``T_i = max(0, k_c e_i + c_c de_i)``; capstan friction in the disk holes over the wrap
    angle ``theta + theta_0``: ``T_servo = T exp(+mu Theta sigma / 2)``,
    ``T_tip = T exp(-mu Theta sigma / 2)``, ``sigma = tanh(v_slide / v_s)``; generalized force
    ``tau = -A^T T_tip`` (contract), shaft load ``-r_p T_servo``.

Servos (4 x MX-64)
    shaft angle/velocity with reflected inertia, viscous + smoothed Coulomb gear friction
    (linearly implicit, so the steep friction slope is stable), first-order torque (current)
    lag, torque limit and linear torque-speed curve (speed limit), torque mode / position mode
    (PD(+I) on the quantised 0.088 deg encoder) / off, overload (torque demand at the limit
    for longer than ``servo_overload_time_s``) and overheating (one-node thermal model,
    ``C dT/dt = I^2 R - (T - T_amb) / R_th``) -> Dynamixel hardware-error bits and shutdown.
    Servos are sub-stepped (``servo_substeps``) and coupled to the arm by the substep-averaged
    tip tension (equal and opposite impulses).

Integration: fixed step (default 1 kHz), semi-implicit (symplectic) Euler for the arm with one
mass-matrix solve per step; exact exponential update of the torque lag; deterministic for a
given seed (the only random input is the optional Ornstein-Uhlenbeck torque disturbance).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contiro_mock_hardware import kernels
from contiro_mock_hardware.disturbances import (
    DisturbanceSchedule,
    ForceWindow,
    ImpulseEvent,
    ParameterPerturbation,
    PayloadStep,
    SinusoidalForce,
)
from contiro_mock_hardware.dynamixel_tables import (
    STALL_CURRENT_A_12V,
    STALL_TORQUE_NM_12V,
    SUPPLY_VOLTAGE_V,
)
from contiro_mock_hardware.obstacles import (
    CylinderShape,
    Obstacle,
    ObstacleField,
    ObstacleSnapshot,
    SliderMotion,
    SphereShape,
)
from contiro_model.cables import cable_matrix, servo_angles_from_bending_vector
from contiro_model.kinematics import (
    backbone_point_derivatives,
    backbone_points,
    quaternion_xyzw_from_rotation,
    tip_position,
    tip_rotation,
    validate_bending_vector,
)
from contiro_model.rig import RigParameters

FloatArray = NDArray[np.float64]

__all__ = [
    'HW_ERROR_OVERHEAT',
    'HW_ERROR_OVERLOAD',
    'GroundTruth',
    'Plant',
    'PlantBase',
    'PlantConfig',
    'PlantState',
    'ServoMode',
    'ServoState',
    'flex_shape',
    'servo_constants',
]

# The servo alarms the plant raises, as Dynamixel Hardware Error Status bits.
HW_ERROR_OVERLOAD = kernels.HW_ERROR_OVERLOAD
HW_ERROR_OVERHEAT = kernels.HW_ERROR_OVERHEAT


class ServoMode(enum.StrEnum):
    """Servo operating state: torque off, current (torque) control, position control."""

    OFF = 'off'
    TORQUE = 'torque'
    POSITION = 'position'


def flex_shape(arc_fractions: ArrayLike) -> FloatArray:
    """Shape ``delta(f) = (1 - cos(pi f)) / 2`` of the first flexible mode (``f = s / L``).

    Lateral deflection per unit tip deflection of a beam clamped at the base and guided at the
    tip (rotation zero at both ends): its curvature ``~cos(pi f)`` integrates to zero over the
    arm, so the tip orientation and all cable lengths are unchanged by the mode.
    """
    f = np.asarray(arc_fractions, dtype=np.float64)
    out: FloatArray = 0.5 * (1.0 - np.cos(np.pi * f))
    return out


# --------------------------------------------------------------------------- configuration
def _check(
    name: str, value: float, lo: float, hi: float = math.inf, *, open_lo: bool = False
) -> None:
    ok = math.isfinite(value) and (value > lo if open_lo else value >= lo) and value <= hi
    if not ok:
        bound = f'({lo}' if open_lo else f'[{lo}'
        raise ValueError(f'PlantConfig.{name} = {value!r} is outside {bound}, {hi}]')


@dataclass(frozen=True)
class PlantConfig:
    """Plant parameters: the rig's constants plus the plant-only (assumed) extras.

    ``None`` means "take it from the rig" (see the resolved properties). All values SI; every
    assumed default is listed with its reasoning in docs/mock_hardware.md.
    """

    rig: RigParameters
    dt_s: float = 1e-3
    payload_kg: float | None = None
    flex_mode_frequency_hz: float | None = None
    flex_mode_damping_ratio: float | None = None
    # arm
    bending_stiffness_cubic_per_rad2: float = 0.1  # K(theta) = K (1 + c3 theta^2)
    bending_stop_stiffness_nm_per_rad: float = 50.0
    bending_stop_damping_nms_per_rad: float = 0.5
    # cables
    cable_damping_ns_per_m: float = 5.0
    cable_zero_stretch_m: float | None = None  # stretch at q = 0, u = 0 (None: pretension/k_c)
    cable_base_wrap_rad: float = 0.2
    cable_friction_smoothing_m_s: float = 1e-3
    # servos
    servo_shaft_inertia_kg_m2: float = 2e-3
    servo_viscous_friction_nms_per_rad: float = 0.05
    servo_coulomb_friction_nm: float = 0.1
    servo_friction_smoothing_rad_s: float = 0.005
    servo_position_bandwidth_hz: float = 30.0
    servo_position_damping_ratio: float = 0.7
    servo_position_integral_rate_hz: float = 0.0  # Ki = Kp * 2 pi f_i (MX default I gain 0)
    servo_torque_time_constant_s: float | None = None  # None: rig.servo_response_time_s / 3
    servo_torque_constant_nm_per_a: float = STALL_TORQUE_NM_12V / STALL_CURRENT_A_12V
    servo_winding_resistance_ohm: float = SUPPLY_VOLTAGE_V / STALL_CURRENT_A_12V
    servo_thermal_capacity_j_per_k: float = 30.0
    servo_thermal_resistance_k_per_w: float = 2.5
    ambient_temperature_degc: float = 25.0
    servo_temperature_limit_degc: float = 80.0
    servo_overload_time_s: float = 1.0
    servo_overload_fraction: float = 0.98
    servo_substeps: int = 2
    flex_mode_enabled: bool = True  # False: w frozen at 0 (CC-only arm, no residual vibration)
    # outputs and disturbances
    clearance_sample_count: int = 25
    disturbance_torque_std_nm: float = 0.0
    disturbance_torque_bandwidth_hz: float = 5.0
    # MuJoCo chain only (mujoco_model.py): rotor inertia added to every hinge for a stable
    # 1 ms step, and the first flexible mode's damping ratio (None: rig.flex_mode_damping_ratio)
    chain_joint_armature_kg_m2: float = 5e-5
    chain_damping_ratio_value: float | None = None
    # u-grid of the tabulated kinematic sums
    table_step_rad: float = 0.04
    table_margin_rad: float = 0.3

    def __post_init__(self) -> None:
        _check('dt_s', self.dt_s, 1e-5, 0.01)
        if self.payload_kg is not None:
            _check('payload_kg', self.payload_kg, 0.0, self.rig.payload_max_kg)
        if self.flex_mode_frequency_hz is not None:
            _check('flex_mode_frequency_hz', self.flex_mode_frequency_hz, 0.0, 200.0, open_lo=True)
        if self.flex_mode_damping_ratio is not None:
            _check('flex_mode_damping_ratio', self.flex_mode_damping_ratio, 0.0, 1.0)
        _check('bending_stiffness_cubic_per_rad2', self.bending_stiffness_cubic_per_rad2, 0.0)
        _check('bending_stop_stiffness_nm_per_rad', self.bending_stop_stiffness_nm_per_rad, 0.0)
        _check('bending_stop_damping_nms_per_rad', self.bending_stop_damping_nms_per_rad, 0.0)
        _check('cable_damping_ns_per_m', self.cable_damping_ns_per_m, 0.0)
        if self.cable_zero_stretch_m is not None:
            _check('cable_zero_stretch_m', self.cable_zero_stretch_m, -0.1, 0.1)
        _check('cable_base_wrap_rad', self.cable_base_wrap_rad, 0.0, 2.0 * math.pi)
        _check('cable_friction_smoothing_m_s', self.cable_friction_smoothing_m_s, 0.0, open_lo=True)
        _check('servo_shaft_inertia_kg_m2', self.servo_shaft_inertia_kg_m2, 0.0, open_lo=True)
        _check('servo_viscous_friction_nms_per_rad', self.servo_viscous_friction_nms_per_rad, 0.0)
        _check('servo_coulomb_friction_nm', self.servo_coulomb_friction_nm, 0.0)
        _check(
            'servo_friction_smoothing_rad_s',
            self.servo_friction_smoothing_rad_s,
            0.0,
            open_lo=True,
        )
        _check('servo_position_bandwidth_hz', self.servo_position_bandwidth_hz, 0.0, open_lo=True)
        _check('servo_position_damping_ratio', self.servo_position_damping_ratio, 0.0, 5.0)
        _check('servo_position_integral_rate_hz', self.servo_position_integral_rate_hz, 0.0)
        if self.servo_torque_time_constant_s is not None:
            _check(
                'servo_torque_time_constant_s',
                self.servo_torque_time_constant_s,
                0.0,
                1.0,
                open_lo=True,
            )
        _check(
            'servo_torque_constant_nm_per_a', self.servo_torque_constant_nm_per_a, 0.0, open_lo=True
        )
        _check('servo_winding_resistance_ohm', self.servo_winding_resistance_ohm, 0.0)
        _check(
            'servo_thermal_capacity_j_per_k', self.servo_thermal_capacity_j_per_k, 0.0, open_lo=True
        )
        _check(
            'servo_thermal_resistance_k_per_w',
            self.servo_thermal_resistance_k_per_w,
            0.0,
            open_lo=True,
        )
        _check('ambient_temperature_degc', self.ambient_temperature_degc, -40.0, 80.0)
        _check('servo_temperature_limit_degc', self.servo_temperature_limit_degc, 0.0, 150.0)
        _check('servo_overload_time_s', self.servo_overload_time_s, 0.0, open_lo=True)
        _check('servo_overload_fraction', self.servo_overload_fraction, 0.0, 1.0, open_lo=True)
        if not isinstance(self.servo_substeps, int) or not 1 <= self.servo_substeps <= 100:
            raise ValueError('PlantConfig.servo_substeps must be an int in [1, 100]')
        if not isinstance(self.flex_mode_enabled, bool):
            raise ValueError('PlantConfig.flex_mode_enabled must be a bool')
        if not isinstance(self.clearance_sample_count, int) or self.clearance_sample_count < 2:
            raise ValueError('PlantConfig.clearance_sample_count must be an int >= 2')
        _check('disturbance_torque_std_nm', self.disturbance_torque_std_nm, 0.0)
        _check(
            'disturbance_torque_bandwidth_hz',
            self.disturbance_torque_bandwidth_hz,
            0.0,
            open_lo=True,
        )
        _check('chain_joint_armature_kg_m2', self.chain_joint_armature_kg_m2, 0.0, 1.0)
        if self.chain_damping_ratio_value is not None:
            _check('chain_damping_ratio_value', self.chain_damping_ratio_value, 0.0, 1.0)
        _check('table_step_rad', self.table_step_rad, 1e-3, 0.2)
        _check('table_margin_rad', self.table_margin_rad, 0.05, 1.0)

    @classmethod
    def from_rig(cls, rig: RigParameters, **overrides: object) -> PlantConfig:
        """Config for ``rig`` with keyword overrides of the extras (``ValueError`` if unknown)."""
        names = {f.name for f in dataclasses.fields(cls)} - {'rig'}
        unknown = set(overrides) - names
        if unknown:
            raise ValueError(f'unknown PlantConfig field(s): {", ".join(sorted(unknown))}')
        return cls(rig, **overrides)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ resolved values
    @property
    def initial_payload_kg(self) -> float:
        """Tip payload at start [kg]."""
        return self.rig.payload_kg if self.payload_kg is None else self.payload_kg

    @property
    def mode_frequency_hz(self) -> float:
        """First flexible mode frequency with the CC motion held [Hz]."""
        f = self.flex_mode_frequency_hz
        return self.rig.flex_mode_frequency_hz if f is None else f

    @property
    def mode_damping_ratio(self) -> float:
        """First flexible mode damping ratio [-]."""
        z = self.flex_mode_damping_ratio
        return self.rig.flex_mode_damping_ratio if z is None else z

    @property
    def chain_damping_ratio(self) -> float:
        """Damping ratio of the MuJoCo chain's first flexible mode [-]."""
        z = self.chain_damping_ratio_value
        return self.rig.flex_mode_damping_ratio if z is None else z

    @property
    def zero_stretch_m(self) -> float:
        """Cable stretch at servo angle 0 and u = 0 [m] (default: pretension / k_c)."""
        if self.cable_zero_stretch_m is not None:
            return self.cable_zero_stretch_m
        return self.rig.cable_pretension_n / self.rig.cable_stiffness_n_per_m

    @property
    def torque_time_constant_s(self) -> float:
        """Servo torque (current) lag [s]; default: 95 % of a step within the response time."""
        tc = self.servo_torque_time_constant_s
        return self.rig.servo_response_time_s / 3.0 if tc is None else tc

    @property
    def position_gains(self) -> tuple[float, float, float]:
        """Servo position loop ``(Kp [N m/rad], Ki [N m/(rad s)], Kd [N m s/rad])``."""
        omega = 2.0 * math.pi * self.servo_position_bandwidth_hz
        j = self.servo_shaft_inertia_kg_m2
        kp = j * omega * omega
        kd = 2.0 * self.servo_position_damping_ratio * omega * j
        ki = kp * 2.0 * math.pi * self.servo_position_integral_rate_hz
        return kp, ki, kd

    @property
    def table_extent_rad(self) -> float:
        """Half-width of the u grid [rad]."""
        return self.rig.max_bending_rad + self.table_margin_rad


# --------------------------------------------------------------------------- kinematic table
_BLOCK = 104  # per mass group: M (16), G (12), Christoffel C (64), B (12)
_ROW = 2 * _BLOCK + 12  # + the tip's Jq (12)


@dataclass(frozen=True)
class _Table:
    step: float
    n: int  # grid index 0..2n  <->  u = (k - n) step
    data: FloatArray  # (2n+1, 2n+1, _ROW): [disk sums, tip sums, tip Jq]


def _group_sums(
    jq: FloatArray, djq: FloatArray, dnorm: FloatArray, delta: FloatArray
) -> list[FloatArray]:
    """Unit-mass sums over the points of one group (axis 1), per grid node (axis 0).

    ``jq`` (N, P, 3, 4) point Jacobians, ``djq`` (N, P, 3, 4, 2) their u-derivatives,
    ``dnorm`` (N, P, 3, 2, 2) the u-derivatives of the mode directions N, ``delta`` (P,).
    Returns M (N,16), G (N,12), C (N,64) and B (N,12) (see ``_build_table``).
    """
    count = jq.shape[0]
    mass = np.einsum('npai,npak->nik', jq, jq)
    dmass = np.einsum('npail,npak->nikl', djq, jq)
    dmass = dmass + np.swapaxes(dmass, 1, 2)  # dM_ik/du_l (N, 4, 4, 2)
    dm_full = np.zeros((count, 4, 4, 4))
    dm_full[..., :2] = dmass  # dM_ik/dq_l, zero for l = w
    chris = dm_full.copy()
    chris[:, :2] -= 0.5 * np.moveaxis(dm_full, 3, 1)[:, :2]  # - 1/2 dM_kl/dq_i, i in u
    gmap = np.swapaxes(jq.sum(axis=1), -1, -2)
    bmat = np.einsum('p,npabl->nlab', delta, dnorm)  # sum delta dN[a, b]/du_l
    return [
        mass.reshape(count, 16),
        gmap.reshape(count, 12),
        chris.reshape(count, 64),
        bmat.reshape(count, 12),
    ]


@functools.lru_cache(maxsize=8)
def _build_table(length_m: float, disk_count: int, step: float, extent: float) -> _Table:
    """Tabulate the mass-weighted kinematic sums on a u grid (unit masses per group).

    With the point Jacobians ``Jq_j = [dp_j/du, delta_j N_j]`` (contiro_model kinematics,
    ``N_j`` = x/y axes of the CC frame at ``s_j``), per node and for the disk group (unit mass
    at every disk) and the tip group (unit mass at the tip):

    * ``M = sum Jq^T Jq`` (4x4), the kinetic energy ``T = dq^T M(u) dq / 2``;
    * ``G = sum Jq^T`` (4x3), gravity ``G g``;
    * the Christoffel form ``C_ikl = dM_ik/dq_l - dM_kl/dq_i / 2`` (velocity terms
      ``C_ikl dq_k dq_l`` of Lagrange's equations, so the model conserves energy);
    * ``B_lab = sum delta dN_ab/du_l``, the O(w) part of the gravity force on u;

    plus the tip's ``Jq`` (3x4) for tip forces. ``dN/du`` by central differences of
    ``tip_rotation`` (h = 1e-6 rad).
    """
    n = math.ceil(extent / step)
    grid = step * np.arange(-n, n + 1, dtype=np.float64)
    uu = np.stack(np.meshgrid(grid, grid, indexing='ij'), axis=-1).reshape(-1, 2)
    fractions = np.arange(1, disk_count + 1, dtype=np.float64) / disk_count
    _, jac, hess = backbone_point_derivatives(uu, fractions, length_m)
    arg = uu[:, None, :] * fractions[:, None]
    rot = tip_rotation(arg, length_m)
    h = 1e-6
    dnorm = np.empty((*rot.shape[:2], 3, 2, 2))
    for axis in range(2):
        offset = np.zeros(2)
        offset[axis] = h
        diff = tip_rotation(arg + offset, length_m) - tip_rotation(arg - offset, length_m)
        dnorm[..., axis] = (fractions[None, :, None, None] / (2.0 * h)) * diff[..., :2]
    delta = flex_shape(fractions)
    jq = np.concatenate([jac, delta[None, :, None, None] * rot[..., :2]], axis=-1)
    djq = np.concatenate([hess, delta[None, :, None, None, None] * dnorm], axis=-2)
    disk = _group_sums(jq, djq, dnorm, delta)
    tip = _group_sums(jq[:, -1:], djq[:, -1:], dnorm[:, -1:], delta[-1:])
    count = uu.shape[0]
    data = np.concatenate([*disk, *tip, jq[:, -1].reshape(count, 12)], axis=-1)
    side = 2 * n + 1
    table = np.ascontiguousarray(data.reshape(side, side, _ROW))
    table.setflags(write=False)
    return _Table(step=step, n=n, data=table)


# --------------------------------------------------------------------------- state snapshots
@dataclass(frozen=True)
class ServoState:
    """Servo ground truth and device-level readings (tuples over servos 0..3)."""

    mode: tuple[ServoMode, ...]
    torque_enabled: tuple[bool, ...]
    angle_rad: tuple[float, ...]  # true shaft angle
    angle_measured_rad: tuple[float, ...]  # quantised to rig.servo_resolution_rad
    velocity_rad_s: tuple[float, ...]
    torque_nm: tuple[float, ...]  # motor output torque (after the lag, before gear friction)
    current_a: tuple[float, ...]
    temperature_degc: tuple[float, ...]
    error_flags: tuple[int, ...]  # Dynamixel Hardware Error Status bits


@dataclass(frozen=True)
class PlantState:
    """A snapshot of the plant: arm, tip sensors' ground truth, servos, cables, obstacles."""

    time_s: float
    u: FloatArray  # bending vector (2,) [rad]
    du: FloatArray  # (2,) [rad/s]
    w: FloatArray  # flexible-mode tip deflection (2,) [m], tip-frame x/y
    dw: FloatArray  # (2,) [m/s]
    payload_kg: float
    tip_position_m: FloatArray  # (3,) incl. the flexible deflection
    tip_rotation: FloatArray  # (3, 3) tip frame in world (z = backbone tangent)
    tip_quaternion_xyzw: FloatArray  # (4,)
    tip_velocity_m_s: FloatArray  # (3,)
    backbone_points_m: FloatArray  # (clearance_sample_count, 3), base to tip, incl. w
    imu_specific_force_m_s2: FloatArray  # (3,) tip frame: R^T (a - g)
    imu_angular_rate_rad_s: FloatArray  # (3,) tip frame
    servos: ServoState
    cable_tension_n: FloatArray  # (4,) elastic tension (mid-cable)
    cable_tension_servo_n: FloatArray  # (4,) at the spool (capstan friction included)
    cable_tension_tip_n: FloatArray  # (4,) at the tip disk
    cable_slack: tuple[bool, ...]
    tip_force_n: FloatArray  # scripted tip force (3,) [N] (world)
    disturbance_torque_nm: FloatArray  # random generalized torque on u (2,)
    obstacles: tuple[ObstacleSnapshot, ...]
    clearance_m: dict[str, float]  # per obstacle id: backbone tube (disk radius) clearance
    min_clearance_m: float  # +inf without obstacles
    contacts: tuple[str, ...]  # ids with clearance <= 0
    sonar_range_m: float | None  # nearest surface in the beam, None if none within max range


class GroundTruth:
    """The part of :class:`PlantState` the mock's /mock/* ground truth publishes, filled in
    place by :meth:`Plant.ground_truth_into` (preallocated: the arrays are reused, so copy what
    must outlive the next fill). Same values as the full snapshot's fields of the same names;
    ``contact`` is ``bool(PlantState.contacts)``."""

    def __init__(self) -> None:
        self.time_s = 0.0
        self.u = np.zeros(2)  # [rad]
        self.du = np.zeros(2)  # [rad/s]
        self.tip_position_m = np.zeros(3)
        self.tip_quaternion_xyzw = np.array([0.0, 0.0, 0.0, 1.0])
        self.imu_specific_force_m_s2 = np.zeros(3)
        self.cable_tension_n = np.zeros(4)  # elastic tension (mid-cable) [N]
        self.min_clearance_m = math.inf
        self.contact = False
        self.obstacles: tuple[ObstacleSnapshot, ...] = ()


# --------------------------------------------------------------------------- the plant
@dataclass
class _Servo:
    mode: ServoMode = ServoMode.OFF
    goal: float = 0.0
    q: float = 0.0
    v: float = 0.0
    torque: float = 0.0
    integral: float = 0.0
    temperature: float = 25.0
    overload_timer: float = 0.0
    error: int = 0


_MODE_CODE = {
    ServoMode.OFF: kernels.MODE_OFF,
    ServoMode.TORQUE: kernels.MODE_TORQUE,
    ServoMode.POSITION: kernels.MODE_POSITION,
}
_CODE_MODE = {code: mode for mode, code in _MODE_CODE.items()}


class _ServoLike(Protocol):
    """What the plant reads and writes of a servo (``_Servo`` or ``_ServoView``)."""

    mode: ServoMode
    goal: float
    q: float
    v: float
    torque: float
    integral: float
    temperature: float
    overload_timer: float
    error: int


def _row_field(index: int) -> Any:
    """A float property stored at ``index`` of a ``_ServoView``'s row."""

    def fget(self: _ServoView) -> float:
        return float(self._row[index])

    def fset(self: _ServoView, value: float) -> None:
        self._row[index] = value

    return property(fget, fset)


class _ServoView:
    """A servo of the compiled plant: the ``_Servo`` fields read from and written to one row of
    the kernel's servo array (so the kernel needs no packing of Python objects per call)."""

    __slots__ = ('_row',)

    def __init__(self, row: FloatArray) -> None:
        self._row = row

    @property
    def mode(self) -> ServoMode:
        return _CODE_MODE[float(self._row[kernels.S_MODE])]

    @mode.setter
    def mode(self, value: ServoMode) -> None:
        self._row[kernels.S_MODE] = _MODE_CODE[value]

    @property
    def error(self) -> int:
        return int(self._row[kernels.S_ERROR])

    @error.setter
    def error(self, value: int) -> None:
        self._row[kernels.S_ERROR] = float(value)

    goal = _row_field(kernels.S_GOAL)
    q = _row_field(kernels.S_Q)
    v = _row_field(kernels.S_V)
    torque = _row_field(kernels.S_TORQUE)
    integral = _row_field(kernels.S_INTEGRAL)
    temperature = _row_field(kernels.S_TEMP)
    overload_timer = _row_field(kernels.S_OVERLOAD)


@dataclass
class _Params:
    """Current (possibly perturbed) physical parameters."""

    payload_kg: float
    stiffness_scale: float = 1.0
    damping_scale: float = 1.0
    mass_scale: float = 1.0
    friction_scale: float = 1.0


@dataclass
class _Last:
    """Quantities of the last step (for the IMU and the cable outputs)."""

    ddq: FloatArray = field(default_factory=lambda: np.zeros(4))
    tension: list[float] | FloatArray = field(default_factory=lambda: [0.0] * 4)
    tension_servo: list[float] | FloatArray = field(default_factory=lambda: [0.0] * 4)
    tension_tip: list[float] | FloatArray = field(default_factory=lambda: [0.0] * 4)
    tip_force: FloatArray = field(default_factory=lambda: np.zeros(3))


def servo_constants(config: PlantConfig) -> FloatArray:
    """The kernels' constant array with the servo, cable and disturbance entries set (what
    ``kernels.servo_substeps`` reads); each plant adds its arm's."""
    cfg = config
    rig = config.rig
    k = kernels
    consts = np.zeros(k.CONST_SIZE)
    kp, ki, kd = cfg.position_gains
    consts[k.C_RP] = rig.pulley_radius_m
    consts[k.C_KC] = rig.cable_stiffness_n_per_m
    consts[k.C_CC] = cfg.cable_damping_ns_per_m
    consts[k.C_E0] = cfg.zero_stretch_m
    consts[k.C_MU] = rig.cable_friction_coefficient
    consts[k.C_WRAP0] = cfg.cable_base_wrap_rad
    consts[k.C_VS] = cfg.cable_friction_smoothing_m_s
    consts[k.C_RES] = rig.servo_resolution_rad
    consts[k.C_TAU_LIM] = rig.servo_torque_limit_nm
    consts[k.C_V_NL] = rig.servo_max_speed_rad_s
    consts[k.C_INERTIA] = cfg.servo_shaft_inertia_kg_m2
    consts[k.C_B_VISC] = cfg.servo_viscous_friction_nms_per_rad
    consts[k.C_T_COUL] = cfg.servo_coulomb_friction_nm
    consts[k.C_V_F] = cfg.servo_friction_smoothing_rad_s
    consts[k.C_TORQUE_TC] = cfg.torque_time_constant_s
    consts[k.C_KP], consts[k.C_KI], consts[k.C_KD] = kp, ki, kd
    consts[k.C_KT] = cfg.servo_torque_constant_nm_per_a
    consts[k.C_R_W] = cfg.servo_winding_resistance_ohm
    consts[k.C_C_TH] = cfg.servo_thermal_capacity_j_per_k
    consts[k.C_R_TH] = cfg.servo_thermal_resistance_k_per_w
    consts[k.C_AMB] = cfg.ambient_temperature_degc
    consts[k.C_T_LIM] = cfg.servo_temperature_limit_degc
    consts[k.C_SAT_FRAC] = cfg.servo_overload_fraction
    consts[k.C_T_OVER] = cfg.servo_overload_time_s
    consts[k.C_N_SUB] = cfg.servo_substeps
    consts[k.C_DIST_STD] = cfg.disturbance_torque_std_nm
    consts[k.C_DIST_BW] = cfg.disturbance_torque_bandwidth_hz
    return consts


class PlantBase:
    """What every plant of the mock shares: the servo command interface, the obstacles and
    scripted disturbances, stepping in whole steps, the servo readings and the snapshot.

    Subclasses keep the servo rows in ``_servos`` (``_ServoLike``), the current parameters
    in ``_params``, the time in ``_t``, and provide ``_run(count, dt)``, ``_imu()``,
    ``tip_pose()`` and ``_build_state()``.
    """

    _config: PlantConfig
    _rig: RigParameters
    _seed: int
    _compiled: bool
    _obstacles: ObstacleField
    _disturbances: DisturbanceSchedule
    _state_cache: PlantState | None
    _servos: list[_ServoLike]
    _params: _Params
    _t: float
    _k_servos: FloatArray
    _random_torque: FloatArray

    def _run(self, count: int, dt: float) -> None:
        """``count`` steps of ``dt`` in blocks (``_advance_block``) that each run up to the next
        scripted one-shot event, applied (``_apply_events``) at the first step whose midpoint
        reaches it."""
        while count > 0:
            one_shots = self._disturbances.one_shots
            if one_shots:
                # steps certainly before the event (one step of margin for rounding of t)
                free = math.floor((one_shots[0].t_s - self._t) / dt - 0.5) - 1
                if free < 1:
                    self._apply_events(self._t + 0.5 * dt)
                    free = 1
                n = min(count, free)
            else:
                n = count
            self._advance_block(n, dt)
            count -= n

    def _advance_block(self, n: int, dt: float) -> None:
        raise NotImplementedError

    def _apply_events(self, t: float) -> None:
        raise NotImplementedError

    def _imu(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        raise NotImplementedError

    def tip_pose(self) -> tuple[FloatArray, FloatArray]:
        """Tip position (3,) [m] and rotation (3, 3) in the world frame."""
        raise NotImplementedError

    @property
    def u(self) -> FloatArray:
        """Bending vector (2,) [rad]."""
        raise NotImplementedError

    def reset(
        self,
        u: ArrayLike = (0.0, 0.0),
        du: ArrayLike = (0.0, 0.0),
        w: ArrayLike = (0.0, 0.0),
        dw: ArrayLike = (0.0, 0.0),
        servo_angles_rad: ArrayLike | None = None,
        time_s: float = 0.0,
    ) -> None:
        """Reset the arm, the servos and the time (each plant says how)."""
        raise NotImplementedError

    def clearances(self) -> dict[str, float]:
        """Clearance [m] of the backbone tube (disk radius) to every obstacle."""
        radius = 0.5 * self._rig.disk_diameter_m
        return self._obstacles.clearances(self._truth_points(), radius, self._t)

    @property
    def du(self) -> FloatArray:
        """Bending-vector rate (2,) [rad/s]."""
        raise NotImplementedError

    @property
    def w(self) -> FloatArray:
        """Flexible tip deflection (2,) [m] (each plant says of what)."""
        raise NotImplementedError

    @property
    def dw(self) -> FloatArray:
        """Rate of :attr:`w` (2,) [m/s]."""
        raise NotImplementedError

    def _truth_points(self) -> FloatArray:
        """Backbone points (M, 3) [m], base to tip, for the clearances."""
        raise NotImplementedError

    def _tip_velocity(self, jac: FloatArray, rot: FloatArray) -> FloatArray:
        """Tip velocity (3,) [m/s], world frame (``jac``: the CC tip Jacobian at ``u``,
        ``rot``: the tip rotation)."""
        raise NotImplementedError

    def _tensions(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Cable tensions (4,) [N]: elastic (mid-cable), at the spool, at the tip (copies)."""
        raise NotImplementedError

    def _tip_force_n(self) -> FloatArray:
        """Scripted tip force of the last step (3,) [N], world frame (a copy)."""
        raise NotImplementedError

    def ground_truth_into(self, out: GroundTruth) -> GroundTruth:
        """Fill ``out`` with the ground truth /mock/* publishes; cheaper than :attr:`state`
        (no sonar cone, servo state, per-obstacle dict or the other tension arrays), and it
        reuses ``out``'s arrays. Returns ``out``."""
        out.time_s = self._t
        out.u[:] = self.u
        out.du[:] = self.du
        points = self._truth_points()
        out.tip_position_m[:] = points[-1]
        specific, _rate, _jac, rot = self._imu()
        out.imu_specific_force_m_s2[:] = specific
        out.tip_quaternion_xyzw[:] = quaternion_xyzw_from_rotation(rot)
        out.cable_tension_n[:] = self._tensions()[0]
        if self._obstacles.obstacles:
            # min over obstacles and points of the signed distance, less the tube radius
            dist = self._obstacles.signed_distances(points, self._t)
            out.min_clearance_m = float(dist.min()) - 0.5 * self._rig.disk_diameter_m
        else:
            out.min_clearance_m = math.inf
        out.contact = out.min_clearance_m <= 0.0
        out.obstacles = self._obstacles.snapshots(self._t)
        return out

    def _build_state(self) -> PlantState:
        rig = self._rig
        points = self._truth_points()
        tip = points[-1].copy()
        specific, rate, jac, rot = self._imu()
        clear = self._obstacles.clearances(points, 0.5 * rig.disk_diameter_m, self._t)
        min_clear = min(clear.values()) if clear else math.inf
        sonar = self._obstacles.cone_range(
            tip, rot[:, 2], rig.sonar_field_of_view_rad, self._t, rig.sonar_max_range_m
        )
        tension, tension_servo, tension_tip = self._tensions()
        return PlantState(
            time_s=self._t,
            u=self.u,
            du=self.du,
            w=self.w,
            dw=self.dw,
            payload_kg=self._params.payload_kg,
            tip_position_m=tip,
            tip_rotation=rot,
            tip_quaternion_xyzw=quaternion_xyzw_from_rotation(rot),
            tip_velocity_m_s=self._tip_velocity(jac, rot),
            backbone_points_m=points,
            imu_specific_force_m_s2=specific,
            imu_angular_rate_rad_s=rate,
            servos=self.servo_state,
            cable_tension_n=tension,
            cable_tension_servo_n=tension_servo,
            cable_tension_tip_n=tension_tip,
            cable_slack=tuple(bool(x <= 0.0) for x in tension),
            tip_force_n=self._tip_force_n(),
            disturbance_torque_nm=self._random_torque.copy(),
            obstacles=self._obstacles.snapshots(self._t),
            clearance_m=clear,
            min_clearance_m=min_clear,
            contacts=tuple(k for k, v in clear.items() if v <= 0.0),
            sonar_range_m=sonar,
        )

    @property
    def config(self) -> PlantConfig:
        """The configuration."""
        return self._config

    @property
    def seed(self) -> int:
        """The seed of the random disturbance generator."""
        return self._seed

    @property
    def obstacle_field(self) -> ObstacleField:
        """The obstacles (ground truth)."""
        return self._obstacles

    def add_static_sphere(
        self, obstacle_id: str, centre_m: ArrayLike, diameter_m: float | None = None
    ) -> None:
        """Static sphere (default diameter ``rig.static_obstacle_diameter_m``)."""
        diameter = self._rig.static_obstacle_diameter_m if diameter_m is None else diameter_m
        c = np.asarray(centre_m, dtype=np.float64)
        self._add(Obstacle(obstacle_id, SphereShape(0.5 * diameter), _tuple3(c)))

    def add_static_cylinder(
        self,
        obstacle_id: str,
        axis_xy_m: ArrayLike,
        diameter_m: float | None = None,
        z_min_m: float = 0.0,
        z_max_m: float | None = None,
    ) -> None:
        """Static vertical cylinder at ``axis_xy_m`` from ``z_min_m`` to ``z_max_m``.

        Defaults: diameter ``rig.static_obstacle_diameter_m``, top at the arm length.
        """
        diameter = self._rig.static_obstacle_diameter_m if diameter_m is None else diameter_m
        top = self._rig.arm_length_m if z_max_m is None else z_max_m
        xy = np.asarray(axis_xy_m, dtype=np.float64)
        if xy.shape != (2,):
            raise ValueError(f'axis_xy_m must have shape (2,), got {xy.shape}')
        shape = CylinderShape(0.5 * diameter, z_min_m, top)
        self._add(Obstacle(obstacle_id, shape, (float(xy[0]), float(xy[1]), 0.0)))

    def add_slider_obstacle(
        self,
        obstacle_id: str,
        motion: SliderMotion,
        shape: SphereShape | CylinderShape | None = None,
    ) -> None:
        """Dynamic obstacle carried by a linear slider (speed <= ``rig.slider_max_speed_m_s``).

        Default shape: a sphere of ``rig.static_obstacle_diameter_m``.
        """
        if motion.speed_m_s > self._rig.slider_max_speed_m_s:
            raise ValueError(
                f'slider speed {motion.speed_m_s} m/s exceeds rig.slider_max_speed_m_s = '
                f'{self._rig.slider_max_speed_m_s}'
            )
        body = SphereShape(0.5 * self._rig.static_obstacle_diameter_m) if shape is None else shape
        self._add(Obstacle(obstacle_id, body, slider=motion))

    def remove_obstacle(self, obstacle_id: str) -> None:
        """Remove an obstacle by id."""
        self._obstacles.remove(obstacle_id)
        self._state_cache = None

    def _add(self, obstacle: Obstacle) -> None:
        self._obstacles.add(obstacle)
        self._state_cache = None

    @property
    def disturbances(self) -> DisturbanceSchedule:
        """The scripted disturbance schedule."""
        return self._disturbances

    def add_disturbance(
        self,
        event: ImpulseEvent | SinusoidalForce | ForceWindow | PayloadStep | ParameterPerturbation,
    ) -> None:
        """Schedule a disturbance event (see ``disturbances``)."""
        if isinstance(event, PayloadStep) and event.payload_kg > self._rig.payload_max_kg:
            raise ValueError(
                f'payload {event.payload_kg} kg exceeds rig.payload_max_kg = '
                f'{self._rig.payload_max_kg}'
            )
        self._disturbances.add(event)

    @property
    def payload_kg(self) -> float:
        """Current tip payload [kg]."""
        return self._params.payload_kg

    def set_servo_command(self, index: int, mode: ServoMode | str, value: float = 0.0) -> None:
        """Command servo ``index``: ``off``, ``torque`` (value N m) or ``position`` (value rad).

        Torque goals beyond the limit saturate in the servo (as the real current limit does).
        A servo in hardware-error shutdown stays off until ``reboot_servo``.
        """
        if not isinstance(index, int) or not 0 <= index < 4:
            raise ValueError(f'servo index must be 0..3, got {index!r}')
        try:
            servo_mode = ServoMode(mode)
        except ValueError:
            raise ValueError(f'servo mode must be off, torque or position, got {mode!r}') from None
        goal = float(value)
        if not math.isfinite(goal):
            raise ValueError(f'servo {index} goal must be finite, got {value!r}')
        servo = self._servos[index]
        if servo.error:
            return
        if servo_mode != servo.mode:
            servo.integral = 0.0
        servo.mode = servo_mode
        servo.goal = goal
        self._state_cache = None

    def reboot_servo(self, index: int) -> None:
        """Clear servo ``index``'s hardware errors (torque off afterwards, like REBOOT)."""
        if not isinstance(index, int) or not 0 <= index < 4:
            raise ValueError(f'servo index must be 0..3, got {index!r}')
        servo = self._servos[index]
        servo.error = 0
        servo.overload_timer = 0.0
        servo.mode = ServoMode.OFF
        servo.torque = 0.0
        servo.integral = 0.0
        self._state_cache = None

    @property
    def time_s(self) -> float:
        """Simulation time [s]."""
        return self._t

    def step(self, dt_s: float | None = None) -> None:
        """Advance by ``dt_s`` (default ``config.dt_s``) in equal steps of at most ``dt_s``."""
        base = self._config.dt_s
        if dt_s is None:
            self._run(1, base)
            return
        dt = float(dt_s)
        if not math.isfinite(dt) or dt <= 0.0:
            raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
        count = max(1, math.ceil(dt / base - 1e-9))
        self._run(count, dt / count)

    def advance(self, t_end_s: float) -> int:
        """Step with ``config.dt_s`` until ``t_end_s`` (rounded to whole steps); returns steps."""
        t_end = float(t_end_s)
        if not math.isfinite(t_end) or t_end < self._t - 1e-12:
            raise ValueError(f't_end_s = {t_end_s!r} is before the plant time {self._t}')
        count = round((t_end - self._t) / self._config.dt_s)
        self._run(count, self._config.dt_s)
        return count

    def steps(self, count: int) -> None:
        """Exactly ``count`` steps of ``config.dt_s`` (the compiled plant: one kernel call)."""
        if count < 0:
            raise ValueError(f'count must be >= 0, got {count}')
        self._run(int(count), self._config.dt_s)

    @property
    def servo_state(self) -> ServoState:
        """Servo readings (cheap; what the Dynamixel bus emulator exposes)."""
        res = self._rig.servo_resolution_rad
        kt = self._config.servo_torque_constant_nm_per_a
        s = self._servos
        return ServoState(
            mode=tuple(x.mode for x in s),
            torque_enabled=tuple(x.mode is not ServoMode.OFF for x in s),
            angle_rad=tuple(x.q for x in s),
            angle_measured_rad=tuple(res * round(x.q / res) for x in s),
            velocity_rad_s=tuple(x.v for x in s),
            torque_nm=tuple(x.torque for x in s),
            current_a=tuple(x.torque / kt for x in s),
            temperature_degc=tuple(x.temperature for x in s),
            error_flags=tuple(x.error for x in s),
        )

    def servo_measurements(self) -> list[tuple[float, float, float, float, int]]:
        """Per servo ``(angle [rad], velocity [rad/s], current [A], temperature [degC], error
        bits)``: what the bus emulator's present-value registers need, without building a
        ``ServoState`` (the mock reads it every 2 ms)."""
        kt = self._config.servo_torque_constant_nm_per_a
        if self._compiled:
            k = kernels
            return [
                (r[k.S_Q], r[k.S_V], r[k.S_TORQUE] / kt, r[k.S_TEMP], int(r[k.S_ERROR]))
                for r in self._k_servos.tolist()
            ]
        return [(x.q, x.v, x.torque / kt, x.temperature, x.error) for x in self._servos]

    def set_servo_temperature(self, index: int, temperature_degc: float) -> None:
        """Set a servo's winding temperature [degC] (fault-injection / test hook)."""
        if not isinstance(index, int) or not 0 <= index < 4:
            raise ValueError(f'servo index must be 0..3, got {index!r}')
        if not math.isfinite(temperature_degc):
            raise ValueError('temperature_degc must be finite')
        self._servos[index].temperature = float(temperature_degc)
        self._state_cache = None

    def sonar_range_m(self) -> float | None:
        """Nearest obstacle surface in the HC-SR04 cone along the tip z axis [m] or ``None``.

        ``None`` when nothing is within ``rig.sonar_max_range_m``; ranges below the sensor's
        minimum are returned as they are (the sonar emulator reports them as too close).
        """
        pos, rot = self.tip_pose()
        return self._obstacles.cone_range(
            pos, rot[:, 2], self._rig.sonar_field_of_view_rad, self._t, self._rig.sonar_max_range_m
        )

    def imu_reading(self) -> tuple[FloatArray, FloatArray]:
        """Tip specific force (3,) [m/s^2] and angular rate (3,) [rad/s], both in the tip frame.

        ``f = R^T (a_tip - g)`` with ``a_tip = J ddu + d2p/du2 [du, du] + N ddw + 2 Ndot dw
        + (dN/du ddu) w`` (the flexible mode included; accelerations of the last step); the
        rate ``omega = vee(R^T dR/dt)`` of the CC tip frame (the mode does not rotate the tip).
        """
        specific, rate, _, _ = self._imu()
        return specific, rate

    def imu_frame(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``imu_reading()`` and the tip rotation (3, 3) in one pass (the GY-95T's frame)."""
        specific, rate, _, rot = self._imu()
        return specific, rate, rot

    @property
    def state(self) -> PlantState:
        """Full snapshot (cached until the next step; costs ~0.5 ms to build)."""
        if self._state_cache is None:
            self._state_cache = self._build_state()
        return self._state_cache

    def _force_arrays(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The scripted tip forces as the kernel's rows (see ``kernels._tip_force``)."""
        sched = self._disturbances
        impulses = np.array(
            [(e.t_s, e.duration_s, *e.impulse_n_s) for e in sched.impulses], dtype=np.float64
        ).reshape(-1, 5)
        windows = np.array(
            [(e.t_start_s, e.t_end_s, *e.force_n) for e in sched.windows], dtype=np.float64
        ).reshape(-1, 5)
        sinusoids = np.array(
            [
                (e.t_start_s, e.t_end_s, *e.amplitude_n, e.frequency_hz, e.phase_rad)
                for e in sched.sinusoids
            ],
            dtype=np.float64,
        ).reshape(-1, 7)
        return impulses, windows, sinusoids


class Plant(PlantBase):
    """The simulated rig: continuum arm + first flexible mode + cables + 4 servos + world.

    ``Plant(config, seed)``; drive it with ``set_servo_command`` and ``step`` / ``advance``;
    read ``state`` (full snapshot, ~0.5 ms), ``servo_state`` (cheap) or ``sonar_range_m()``.

    ``compiled=True`` (default) integrates with the numba kernel ``kernels.advance`` (several
    steps per call); ``compiled=False`` runs the readable numpy step below, the kernel's oracle.
    """

    def __init__(self, config: PlantConfig, seed: int = 0, *, compiled: bool = True) -> None:
        self._config = config
        self._compiled = bool(compiled)
        rig = config.rig
        self._rig = rig
        self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)
        self._table = _build_table(
            rig.arm_length_m, rig.disk_count, config.table_step_rad, config.table_extent_rad
        )
        self._cable_a = cable_matrix(rig)
        self._a = [(float(r[0]), float(r[1])) for r in self._cable_a]
        self._gravity = np.asarray(rig.gravity_m_s2, dtype=np.float64)
        self._disk_mass = rig.disk_mass_kg + rig.backbone_mass_kg / rig.disk_count
        fractions = np.arange(1, rig.disk_count + 1, dtype=np.float64) / rig.disk_count
        delta = flex_shape(fractions)
        modal_mass = self._disk_mass * float(np.sum(delta * delta)) + config.initial_payload_kg
        omega = 2.0 * math.pi * config.mode_frequency_hz
        self._modal_mass0 = modal_mass
        self._k_w0 = omega * omega * modal_mass
        self._c_w0 = 2.0 * config.mode_damping_ratio * omega * modal_mass
        self._sample_fractions = np.linspace(0.0, 1.0, config.clearance_sample_count)
        self._sample_delta = flex_shape(self._sample_fractions)
        self._kp, self._ki, self._kd = config.position_gains
        self._obstacles = ObstacleField()
        self._disturbances = DisturbanceSchedule()
        self._held = False
        self._state_cache: PlantState | None = None
        if self._compiled:
            self._init_kernel()
        self.reset()

    def _init_kernel(self) -> None:
        """The compiled path's constant arrays and preallocated state/scratch buffers."""
        cfg = self._config
        rig = self._rig
        k = kernels
        consts = servo_constants(cfg)
        consts[k.C_DISK_MASS] = self._disk_mass
        consts[k.C_GX : k.C_GZ + 1] = self._gravity
        consts[k.C_K_B] = rig.bending_stiffness_nm_per_rad
        consts[k.C_C3] = cfg.bending_stiffness_cubic_per_rad2
        consts[k.C_D_B] = rig.bending_damping_nms_per_rad
        consts[k.C_K_W0] = self._k_w0
        consts[k.C_C_W0] = self._c_w0
        consts[k.C_MAX_BEND] = rig.max_bending_rad
        consts[k.C_STOP_K] = cfg.bending_stop_stiffness_nm_per_rad
        consts[k.C_STOP_D] = cfg.bending_stop_damping_nms_per_rad
        consts[k.C_TABLE_STEP] = self._table.step
        consts[k.C_TABLE_N] = self._table.n
        self._k_consts = consts
        self._k_cable_a = np.ascontiguousarray(self._cable_a, dtype=np.float64)
        self._k_servos = np.zeros((4, k.SERVO_FIELDS))
        self._k_params = np.zeros(k.PARAM_SIZE)
        self._k_out = np.zeros(k.OUT_SIZE)
        self._k_work = np.zeros(k.WORK_SIZE)
        self._k_no_noise = np.zeros((0, 2))
        self._k_no_rows5 = np.zeros((0, 5))
        self._k_no_rows7 = np.zeros((0, 7))
        self._k_forces = (self._k_no_rows5, self._k_no_rows5, self._k_no_rows7)
        self._k_forces_revision = -1
        self._k_imu = np.zeros(kernels.IMU_OUT_SIZE)  # the IMU kernel's output
        # compile (first start on a machine) or load the cached machine code now, not in the
        # first step: zero steps, with the very array types the steps will use
        kernels.advance(
            0,
            cfg.dt_s,
            1,
            0.0,
            np.zeros(4),
            np.zeros(4),
            self._k_servos,
            consts,
            self._k_params,
            self._k_cable_a,
            self._table.data,
            np.zeros(2),
            self._k_no_noise,
            *self._k_forces,
            0,
            4,
            self._k_out,
            self._k_work,
        )
        zeros = np.zeros(4)
        kernels.imu(zeros, zeros, zeros, rig.arm_length_m, self._gravity, self._k_imu)

    # ------------------------------------------------------------------ setup
    def reset(
        self,
        u: ArrayLike = (0.0, 0.0),
        du: ArrayLike = (0.0, 0.0),
        w: ArrayLike = (0.0, 0.0),
        dw: ArrayLike = (0.0, 0.0),
        servo_angles_rad: ArrayLike | None = None,
        time_s: float = 0.0,
    ) -> None:
        """Reset the arm state, servos (torque off, cool, no errors) and time.

        ``servo_angles_rad`` default: the angles that match ``u`` (contract map
        ``q = -dl / r_p``), so every cable carries its pretension. Obstacles and scripted
        disturbances are kept; the random generator restarts from the seed.
        """
        vectors = []
        for name, value in (('u', u), ('du', du), ('w', w), ('dw', dw)):
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape != (2,) or not np.all(np.isfinite(arr)):
                raise ValueError(f'{name} must be 2 finite numbers, got {value!r}')
            vectors.append(arr)
        validate_bending_vector(vectors[0], self._rig.max_bending_rad)
        if not self._config.flex_mode_enabled and np.any(np.concatenate(vectors[2:]) != 0.0):
            raise ValueError('w and dw must be 0 when PlantConfig.flex_mode_enabled is False')
        if servo_angles_rad is None:
            q0 = servo_angles_from_bending_vector(vectors[0], self._rig)
        else:
            q0 = np.asarray(servo_angles_rad, dtype=np.float64)
            if q0.shape != (4,) or not np.all(np.isfinite(q0)):
                raise ValueError(f'servo_angles_rad must be 4 finite numbers, got {q0!r}')
        if not math.isfinite(time_s):
            raise ValueError('time_s must be finite')
        self._q = np.concatenate([vectors[0], vectors[2]])
        self._v = np.concatenate([vectors[1], vectors[3]])
        self._t = float(time_s)
        amb = self._config.ambient_temperature_degc
        self._servos: list[_ServoLike]
        if self._compiled:
            sv = self._k_servos
            sv[:] = 0.0
            sv[:, kernels.S_MODE] = kernels.MODE_OFF
            sv[:, kernels.S_Q] = q0
            sv[:, kernels.S_GOAL] = q0
            sv[:, kernels.S_TEMP] = amb
            self._servos = [_ServoView(sv[i]) for i in range(4)]
        else:
            self._servos = [
                _Servo(q=float(q0[i]), goal=float(q0[i]), temperature=amb) for i in range(4)
            ]
        self._params = _Params(payload_kg=self._config.initial_payload_kg)
        self._random_torque = np.zeros(2)
        self._rng = np.random.default_rng(self._seed)
        self._last = _Last()
        if self._compiled:
            out = self._k_out
            out[:] = 0.0
            k = kernels
            self._last.ddq = out[k.O_DDQ : k.O_DDQ + 4]
            self._last.tension = out[k.O_TENSION : k.O_TENSION + 4]
            self._last.tension_servo = out[k.O_TENSION_SERVO : k.O_TENSION_SERVO + 4]
            self._last.tension_tip = out[k.O_TENSION_TIP : k.O_TENSION_TIP + 4]
            self._last.tip_force = out[k.O_TIP_FORCE : k.O_TIP_FORCE + 3]
            self._sync_params()
        self._state_cache = None
        self._arm_substeps = self._required_substeps()
        self._block_bounds = self._free_bounds()
        self._update_cable_outputs()

    def _sync_params(self) -> None:
        """Copy the current parameters into the kernel's array."""
        p = self._params
        kp = self._k_params
        kp[kernels.P_PAYLOAD] = p.payload_kg
        kp[kernels.P_STIFFNESS] = p.stiffness_scale
        kp[kernels.P_DAMPING] = p.damping_scale
        kp[kernels.P_MASS] = p.mass_scale
        kp[kernels.P_FRICTION] = p.friction_scale

    def _free_bounds(self) -> tuple[int, int]:
        block = self._free_block
        return (0, 4) if block is None else (block.start, block.stop)

    def hold_bending(self, held: bool) -> None:
        """Clamp (``True``) or release the CC coordinates u (test fixture: the mode alone)."""
        self._held = bool(held)
        if self._held:
            self._v[:2] = 0.0
        self._arm_substeps = self._required_substeps()
        self._block_bounds = self._free_bounds()

    @property
    def _free_block(self) -> slice | None:
        """The integrated coordinates: None = all four, else a slice of q."""
        mode = self._config.flex_mode_enabled
        if self._held:
            return slice(2, 4) if mode else slice(0, 0)
        return None if mode else slice(0, 2)

    # ------------------------------------------------------------------ integration
    def _run(self, count: int, dt: float) -> None:
        """``count`` steps of ``dt``: the numpy step one by one, or kernel calls between the
        scripted one-shot events (``PlantBase._run``)."""
        if not self._compiled:
            for _ in range(count):
                self._step(dt)
            return
        super()._run(count, dt)

    def _advance_block(self, n: int, dt: float) -> None:
        self._kernel_steps(n, dt)

    def _kernel_steps(self, n: int, dt: float) -> None:
        """``n`` steps of ``dt`` in one call of the compiled kernel."""
        self._state_cache = None
        substeps = self._arm_substeps
        if self._config.disturbance_torque_std_nm > 0.0:
            noise = self._rng.standard_normal((n * substeps, 2))
        else:
            noise = self._k_no_noise
        sched = self._disturbances
        if sched.revision != self._k_forces_revision:
            self._k_forces = self._force_arrays()
            self._k_forces_revision = sched.revision
        impulses, windows, sinusoids = self._k_forces
        lo, hi = self._block_bounds
        self._t = kernels.advance(
            n,
            dt,
            substeps,
            self._t,
            self._q,
            self._v,
            self._k_servos,
            self._k_consts,
            self._k_params,
            self._k_cable_a,
            self._table.data,
            self._random_torque,
            noise,
            impulses,
            windows,
            sinusoids,
            lo,
            hi,
            self._k_out,
            self._k_work,
        )

    def _lookup(self, u0: float, u1: float) -> FloatArray:
        table = self._table
        n2 = 2 * table.n - 1
        x = u0 / table.step + table.n
        y = u1 / table.step + table.n
        i = min(max(math.floor(x), 0), n2)
        j = min(max(math.floor(y), 0), n2)
        fx = min(max(x - i, 0.0), 1.0)
        fy = min(max(y - j, 0.0), 1.0)
        weights = np.array([(1.0 - fx) * (1.0 - fy), (1.0 - fx) * fy, fx * (1.0 - fy), fx * fy])
        block = table.data[i : i + 2, j : j + 2].reshape(4, _ROW)
        out: FloatArray = weights @ block
        return out

    def _apply_events(self, t: float) -> None:
        for event in self._disturbances.due(t):
            if isinstance(event, PayloadStep):
                self._params.payload_kg = event.payload_kg
            else:
                self._params.stiffness_scale = event.stiffness_scale
                self._params.damping_scale = event.damping_scale
                self._params.mass_scale = event.mass_scale
                self._params.friction_scale = event.friction_scale
            self._arm_substeps = self._required_substeps()
            if self._compiled:
                self._sync_params()

    def highest_frequency_hz(self) -> float:
        """Highest linearised natural frequency at u = 0 with all cables taut [Hz].

        Eigenvalues of ``M(0)^-1 K`` for the current payload and parameters, over the
        integrated coordinates (see ``hold_bending`` and ``flex_mode_enabled``); sets the
        number of internal steps (``omega_max dt <= 0.5`` per step, symplectic Euler needs < 2).
        """
        rig = self._rig
        params = self._params
        row = self._lookup(0.0, 0.0)
        m_d = self._disk_mass * params.mass_scale
        mass = m_d * row[:16] + params.payload_kg * row[_BLOCK : _BLOCK + 16]
        k_u = rig.bending_stiffness_nm_per_rad * params.stiffness_scale + 2.0 * (
            rig.cable_stiffness_n_per_m * rig.cable_hole_radius_m**2
        )
        k_w = self._k_w0 * params.stiffness_scale
        block = self._free_block or slice(0, 4)
        if block.stop <= block.start:
            return 0.0
        stiffness = np.diag([k_u, k_u, k_w, k_w])[block, block]
        mass_b = mass.reshape(4, 4)[block, block]
        eig = np.linalg.eigvals(np.linalg.solve(mass_b, stiffness))
        return float(np.sqrt(np.max(np.abs(eig)))) / (2.0 * math.pi)

    def _required_substeps(self) -> int:
        omega_dt = 2.0 * math.pi * self.highest_frequency_hz() * self._config.dt_s
        return max(1, math.ceil(omega_dt / 0.5))

    def _step(self, dt: float) -> None:
        if self._disturbances.one_shots:
            self._apply_events(self._t + 0.5 * dt)
        n = self._arm_substeps
        for _ in range(n):
            self._step_once(dt / n)

    def _step_once(self, dt: float) -> None:
        cfg = self._config
        rig = self._rig
        params = self._params
        t = self._t
        self._state_cache = None
        u0, u1 = float(self._q[0]), float(self._q[1])
        du0, du1 = float(self._v[0]), float(self._v[1])
        theta = math.hypot(u0, u1)

        # --- servos and cables (sub-stepped), mean tip tension for the arm
        tip_t = self._servo_substeps(dt, u0, u1, du0, du1, theta)

        # --- arm: tabulated kinematic sums at u
        row = self._lookup(u0, u1)
        m_d = self._disk_mass * params.mass_scale
        m_t = params.payload_kg
        comb = m_d * row[:_BLOCK] + m_t * row[_BLOCK : 2 * _BLOCK]
        mass = comb[:16].reshape(4, 4)
        gravity = self._gravity
        force = comb[16:28].reshape(4, 3) @ gravity
        force -= comb[28:92].reshape(4, 16) @ np.outer(self._v, self._v).ravel()
        force[:2] += comb[92:104].reshape(2, 6) @ np.outer(gravity, self._q[2:]).ravel()
        # elastic backbone (hardening), damping, mechanical bending stop
        k_b = rig.bending_stiffness_nm_per_rad * params.stiffness_scale
        k_eff = k_b * (1.0 + cfg.bending_stiffness_cubic_per_rad2 * theta * theta)
        d_b = rig.bending_damping_nms_per_rad * params.damping_scale
        f_u0 = -k_eff * u0
        f_u1 = -k_eff * u1
        k_w = self._k_w0 * params.stiffness_scale
        c_w = self._c_w0 * params.damping_scale
        # damping matrix, integrated implicitly (the mass matrix is nearly singular in the
        # direction 'CC bend against mode at fixed tip', where explicit damping is unstable)
        damping = np.diag([d_b, d_b, c_w, c_w])
        excess = theta - rig.max_bending_rad
        if excess > 0.0:
            n0, n1 = u0 / theta, u1 / theta
            push = cfg.bending_stop_stiffness_nm_per_rad * excess
            f_u0 -= push * n0
            f_u1 -= push * n1
            d_stop = cfg.bending_stop_damping_nms_per_rad
            damping[:2, :2] += d_stop * np.array([[n0 * n0, n0 * n1], [n0 * n1, n1 * n1]])
        # cable generalized force tau = -A^T T_tip (contract)
        a = self._a
        f_u0 -= a[0][0] * tip_t[0] + a[1][0] * tip_t[1] + a[2][0] * tip_t[2] + a[3][0] * tip_t[3]
        f_u1 -= a[0][1] * tip_t[0] + a[1][1] * tip_t[1] + a[2][1] * tip_t[2] + a[3][1] * tip_t[3]
        if cfg.disturbance_torque_std_nm > 0.0:
            decay = math.exp(-2.0 * math.pi * cfg.disturbance_torque_bandwidth_hz * dt)
            noise = self._rng.standard_normal(2)
            scale = cfg.disturbance_torque_std_nm * math.sqrt(1.0 - decay * decay)
            self._random_torque = decay * self._random_torque + scale * noise
            f_u0 += float(self._random_torque[0])
            f_u1 += float(self._random_torque[1])
        w0, w1 = float(self._q[2]), float(self._q[3])
        force += np.array([f_u0, f_u1, -k_w * w0, -k_w * w1])
        if self._disturbances.has_forces:
            tip_force = self._tip_force(t, dt)
            jq_tip = row[2 * _BLOCK :].reshape(3, 4)
            force += tip_force @ jq_tip
            self._last.tip_force = tip_force
        else:
            self._last.tip_force = np.zeros(3)

        # semi-implicit Euler: (M + dt D) v+ = M v + dt F(q, v),  q+ = q + dt v+
        v_old = self._v
        block = self._free_block
        if block is None:
            v_new = np.linalg.solve(mass + dt * damping, mass @ v_old + dt * force)
        else:
            v_new = np.zeros(4)
            if block.stop > block.start:
                m_b = mass[block, block]
                lhs = m_b + dt * damping[block, block]
                v_new[block] = np.linalg.solve(lhs, m_b @ v_old[block] + dt * force[block])
        self._last.ddq = (v_new - v_old) / dt
        self._v = v_new
        self._q = self._q + dt * v_new
        self._t = t + dt

    def _tip_force(self, t: float, dt: float) -> FloatArray:
        """Tip force averaged over ``[t, t + dt)`` (impulses and windows exactly)."""
        sched = self._disturbances
        force = np.zeros(3)
        t1 = t + dt
        for imp in sched.impulses:
            overlap = min(t1, imp.t_s + imp.duration_s) - max(t, imp.t_s)
            if overlap > 0.0:
                force += np.asarray(imp.impulse_n_s) * (overlap / (imp.duration_s * dt))
        for win in sched.windows:
            overlap = min(t1, win.t_end_s) - max(t, win.t_start_s)
            if overlap > 0.0:
                force += np.asarray(win.force_n) * (overlap / dt)
        if sched.sinusoids:
            mid = t + 0.5 * dt
            for sin in sched.sinusoids:
                if sin.t_start_s <= mid < sin.t_end_s:
                    arg = 2.0 * math.pi * sin.frequency_hz * (mid - sin.t_start_s) + sin.phase_rad
                    force += np.asarray(sin.amplitude_n) * math.sin(arg)
        return force

    def _servo_substeps(
        self, dt: float, u0: float, u1: float, du0: float, du1: float, theta: float
    ) -> list[float]:
        """Integrate the 4 servo shafts over ``dt``; returns the mean tip tensions [N]."""
        cfg = self._config
        rig = self._rig
        n_sub = cfg.servo_substeps
        h = dt / n_sub
        rp = rig.pulley_radius_m
        kc = rig.cable_stiffness_n_per_m
        cc = cfg.cable_damping_ns_per_m
        e0 = cfg.zero_stretch_m
        mu_half = 0.5 * rig.cable_friction_coefficient * self._params.friction_scale
        wrap = theta + cfg.cable_base_wrap_rad
        vs = cfg.cable_friction_smoothing_m_s
        res = rig.servo_resolution_rad
        tau_lim = rig.servo_torque_limit_nm
        v_nl = rig.servo_max_speed_rad_s
        inertia = cfg.servo_shaft_inertia_kg_m2
        b_visc = cfg.servo_viscous_friction_nms_per_rad
        t_coul = cfg.servo_coulomb_friction_nm
        v_f = cfg.servo_friction_smoothing_rad_s
        lag = 1.0 - math.exp(-h / cfg.torque_time_constant_s)
        kp, ki, kd = self._kp, self._ki, self._kd
        kt = cfg.servo_torque_constant_nm_per_a
        r_w = cfg.servo_winding_resistance_ohm
        c_th = cfg.servo_thermal_capacity_j_per_k
        r_th = cfg.servo_thermal_resistance_k_per_w
        amb = cfg.ambient_temperature_degc
        t_lim = cfg.servo_temperature_limit_degc
        sat_frac = cfg.servo_overload_fraction
        t_over = cfg.servo_overload_time_s
        int_cap = tau_lim / ki if ki > 0.0 else 0.0
        mean_tip = [0.0, 0.0, 0.0, 0.0]
        last_e = [0.0] * 4
        last_s = [0.0] * 4
        last_t = [0.0] * 4
        # cable path changes dl = A u and their rate (paper eq. (3)), as kernels.servo_substeps
        dl = [ai0 * u0 + ai1 * u1 for ai0, ai1 in self._a]
        rates = [ai0 * du0 + ai1 * du1 for ai0, ai1 in self._a]
        for k in range(n_sub):
            tau_k = (k + 0.5) * h
            for i, servo in enumerate(self._servos):
                ddl = rates[i]
                stretch = rp * servo.q + dl[i] + ddl * tau_k + e0
                if stretch > 0.0:
                    tension = max(0.0, kc * stretch + cc * (rp * servo.v + ddl))
                else:
                    tension = 0.0
                # capstan friction: cable slides toward the servo at -ddl
                gain = math.exp(mu_half * wrap * math.tanh(-ddl / vs))
                t_servo = tension * gain
                t_tip = tension / gain
                mean_tip[i] += t_tip / n_sub
                last_e[i], last_s[i], last_t[i] = tension, t_servo, t_tip
                # motor torque demand
                if servo.mode is ServoMode.TORQUE:
                    demand = servo.goal
                elif servo.mode is ServoMode.POSITION:
                    measured = res * round(servo.q / res)
                    err = servo.goal - measured
                    if ki > 0.0:
                        servo.integral = min(max(servo.integral + err * h, -int_cap), int_cap)
                    demand = kp * err + ki * servo.integral - kd * servo.v
                else:
                    demand = 0.0
                if servo.mode is ServoMode.OFF:
                    servo.torque = 0.0
                    servo.overload_timer = 0.0
                else:
                    limit = tau_lim
                    if demand * servo.v > 0.0:
                        limit = tau_lim * max(0.0, 1.0 - abs(servo.v) / v_nl)
                    command = min(max(demand, -limit), limit)
                    servo.torque += lag * (command - servo.torque)
                    if servo.torque * servo.v > 0.0:  # back-EMF: no drive beyond no-load speed
                        cap = tau_lim * max(0.0, 1.0 - abs(servo.v) / v_nl)
                        servo.torque = min(max(servo.torque, -cap), cap)
                    if abs(demand) >= sat_frac * tau_lim:
                        servo.overload_timer += h
                        if servo.overload_timer > t_over:
                            self._shutdown(servo, HW_ERROR_OVERLOAD)
                    else:
                        servo.overload_timer = 0.0
                # shaft: J dv = torque - r_p T_servo - friction(v), friction linearly implicit
                th = math.tanh(servo.v / v_f)
                fric = t_coul * th + b_visc * servo.v
                dfric = t_coul * (1.0 - th * th) / v_f + b_visc
                acc_num = servo.torque - rp * t_servo - fric
                servo.v += h * acc_num / (inertia + h * dfric)
                servo.q += h * servo.v
                # thermal
                current = servo.torque / kt
                heat = current * current * r_w - (servo.temperature - amb) / r_th
                servo.temperature += h * heat / c_th
                if servo.temperature > t_lim:
                    self._shutdown(servo, HW_ERROR_OVERHEAT)
        self._last.tension = last_e
        self._last.tension_servo = last_s
        self._last.tension_tip = last_t
        return mean_tip

    @staticmethod
    def _shutdown(servo: _ServoLike, bit: int) -> None:
        servo.error |= bit
        servo.mode = ServoMode.OFF
        servo.torque = 0.0
        servo.integral = 0.0

    def _update_cable_outputs(self) -> None:
        """Cable tensions of the current state without friction (used after reset)."""
        rig = self._rig
        e0 = self._config.zero_stretch_m
        out = []
        for i, servo in enumerate(self._servos):
            ai0, ai1 = self._a[i]
            stretch = rig.pulley_radius_m * servo.q + ai0 * self._q[0] + ai1 * self._q[1] + e0
            out.append(max(0.0, rig.cable_stiffness_n_per_m * float(stretch)))
        if self._compiled:  # the kernel's output buffer (the _Last fields are views of it)
            k = kernels
            for start in (k.O_TENSION, k.O_TENSION_SERVO, k.O_TENSION_TIP):
                self._k_out[start : start + 4] = out
            return
        self._last.tension = list(out)
        self._last.tension_servo = list(out)
        self._last.tension_tip = list(out)

    # ------------------------------------------------------------------ outputs
    @property
    def u(self) -> FloatArray:
        """Bending vector (2,) [rad] (copy)."""
        return self._q[:2].copy()

    @property
    def du(self) -> FloatArray:
        """Bending-vector rate (2,) [rad/s] (copy)."""
        return self._v[:2].copy()

    @property
    def w(self) -> FloatArray:
        """Flexible-mode tip deflection (2,) [m] (copy)."""
        return self._q[2:].copy()

    @property
    def dw(self) -> FloatArray:
        """Flexible-mode rate (2,) [m/s] (copy)."""
        return self._v[2:].copy()

    def _points(self, u: FloatArray) -> FloatArray:
        """Backbone sample points (M, 3) [m], base to tip, incl. the flexible deflection."""
        length = self._rig.arm_length_m
        if self._compiled:  # kernels.backbone_points: the same terms, one pass over the samples
            out_k: FloatArray = np.empty((self._sample_fractions.shape[0], 3))
            w = self._q
            kernels.backbone_points(
                float(u[0]),
                float(u[1]),
                float(w[2]),
                float(w[3]),
                self._sample_fractions,
                self._sample_delta,
                length,
                out_k,
            )
            return out_k
        fr = self._sample_fractions
        points = backbone_points(u, fr, length)
        rot = tip_rotation(u[None, :] * fr[:, None], length)
        out: FloatArray = points + self._sample_delta[:, None] * (rot[:, :, :2] @ self._q[2:])
        return out

    def tip_pose(self) -> tuple[FloatArray, FloatArray]:
        """Tip position (3,) incl. the flexible deflection and tip rotation (3, 3)."""
        u = self._q[:2]
        length = self._rig.arm_length_m
        rot = tip_rotation(u, length)
        pos = tip_position(u, length) + rot[:, :2] @ self._q[2:]
        return pos, rot

    def _imu(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Specific force, angular rate, tip Jacobian (3, 2) and tip rotation (3, 3)."""
        if self._compiled:  # kernels.imu: the same terms, dR/du analytic
            out = self._k_imu
            kernels.imu(
                self._q, self._v, self._last.ddq, self._rig.arm_length_m, self._gravity, out
            )
            return (
                out[0:3].copy(),
                out[3:6].copy(),
                out[6:12].reshape(3, 2).copy(),  # copies: a PlantState keeps them
                out[12:21].reshape(3, 3).copy(),
            )
        u = self._q[:2].copy()
        du = self._v[:2]
        length = self._rig.arm_length_m
        _, jac, hess = backbone_point_derivatives(u, np.ones(1), length)
        h = 1e-6
        offsets = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
        rots = tip_rotation(u[None, :] + offsets, length)
        rot = rots[0]
        ddq = self._last.ddq
        w = self._q[2:]
        dw = self._v[2:]
        dr0 = (rots[1] - rots[2]) / (2.0 * h)  # dR/du_0
        dr1 = (rots[3] - rots[4]) / (2.0 * h)
        d_rot = dr0 * du[0] + dr1 * du[1]
        # a = J ddu + H[du, du] + N ddw + 2 Ndot dw + (dN/du ddu) w   (O(w du^2) dropped)
        acc = jac[0] @ ddq[:2] + np.einsum('iab,a,b->i', hess[0], du, du) + rot[:, :2] @ ddq[2:]
        acc += 2.0 * d_rot[:, :2] @ dw + (dr0 * ddq[0] + dr1 * ddq[1])[:, :2] @ w
        specific = rot.T @ (acc - self._gravity)
        omega_hat = rot.T @ d_rot
        rate = 0.5 * np.array(
            [
                omega_hat[2, 1] - omega_hat[1, 2],
                omega_hat[0, 2] - omega_hat[2, 0],
                omega_hat[1, 0] - omega_hat[0, 1],
            ]
        )
        return specific, rate, jac[0], rot

    def _truth_points(self) -> FloatArray:
        return self._points(self._q[:2].copy())

    def _tip_velocity(self, jac: FloatArray, rot: FloatArray) -> FloatArray:
        out: FloatArray = jac @ self._v[:2] + rot[:, :2] @ self._v[2:]
        return out

    def _tensions(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        last = self._last
        return (
            np.array(last.tension, dtype=np.float64),
            np.array(last.tension_servo, dtype=np.float64),
            np.array(last.tension_tip, dtype=np.float64),
        )

    def _tip_force_n(self) -> FloatArray:
        return self._last.tip_force.copy()


def _tuple3(arr: FloatArray) -> tuple[float, float, float]:
    if arr.shape != (3,):
        raise ValueError(f'expected 3 coordinates, got shape {arr.shape}')
    return (float(arr[0]), float(arr[1]), float(arr[2]))
