"""The rig as a MuJoCo multibody, generated from the rig parameters (ROS-free, no XML file).

The backbone is a chain of the rig's ``disk_count`` disks (paper Sec. 3.1: 12 disks over
600 mm). Disk ``j`` sits at arc length ``s_j = j h``, ``h = L / n``; between disks ``j - 1``
and ``j`` the spring is lumped into one elastic ball joint at mid-segment,
``s = (j - 1/2) h``, a spring on its rotation vector (isotropic in bending, as a coil spring
is; two hinges per joint would make the stiffness depend on the bending direction at large
angles). The stiffness of one joint is ``n K`` with ``K`` the constant-curvature stiffness
``rig.bending_stiffness_nm_per_rad``, so a chain bent evenly stores the CC energy
``K theta^2 / 2`` (``n`` joints at ``theta / n`` each); the kernel adds the torsion's
difference, ``n K / (1 + nu) - n K`` on the twist (assumed, as for a round rod, ``nu = 0.3``),
and the hardening. Each joint's rotation stops at ``rig.max_bending_rad / n`` (a MuJoCo ball
limit, solved as a constraint: a stiff penalty spring would not be stable at 1 kHz).

Every disk body carries the disk's mass plus its share of the backbone's, with a disk's
inertia; the tip body also carries the payload (IMU and sonar) as a child body whose mass the
payload steps change. The straight link from one joint to the next is a capsule of the disk
radius, the arm's collision shape (the ground truth's clearance uses the same tube).

Each of the 4 cables is a spatial tendon through the routing holes: a site at the base at the
cable's angle and ``rig.cable_hole_radius_m``, one at every disk, ending at the tip disk. Its
length change from the straight arm is the cable path change ``dl`` of paper eq. (3) that the
servo model (``kernels.servo_substeps``) turns into tension; the tension acts on the chain
through a tendon motor (``ctrl = -T``, pulling). Obstacles are world geoms (static) or mocap
bodies (sliders) that collide with the arm only.

Armature: each joint dof gets ``PlantConfig.chain_joint_armature_kg_m2`` of rotor inertia. The
disks' own rotational inertia about a joint is ~1e-6-1e-5 kg m^2, so without it the chain's
highest local modes sit at several hundred Hz and explicit stepping at 1 ms diverges; the
armature moves them below ~150 Hz while it adds < 0.1 % to the inertia of the bending modes
(it sees the joint rates, which are 1/n of the bending rate). :func:`linear_modes` gives the
frequencies; the tests check the stability margin.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from contiro_mock_hardware.obstacles import CylinderShape, Obstacle, SphereShape
from contiro_mock_hardware.plant import PlantConfig

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    'ChainModel',
    'build_chain_model',
    'chain_mjcf',
    'even_bend_quaternion',
    'linear_modes',
    'tendon_jacobian',
]

POISSON_RATIO = 0.3  # assumed, for the torsion stiffness of the backbone spring
DISK_THICKNESS_M = 0.005  # assumed: 5 mm aluminium disks (rig.yaml: ~9.5 g each)
PAYLOAD_OFFSET_M = 0.01  # the IMU and sonar sit ~1 cm above the tip disk's centre (assumed)
ARM_GROUP = 1  # contype of the arm's capsules
OBSTACLE_GROUP = 1  # conaffinity of the obstacles: arm-obstacle pairs only


@dataclass(frozen=True)
class ChainModel:
    """A compiled chain and where its parts are in MuJoCo's arrays."""

    model: mujoco.MjModel
    segment_m: float  # h = L / n
    joint_qpos: IntArray  # (n,) qpos address of each ball joint's quaternion (w, x, y, z)
    bend_dof: IntArray  # (n, 2) dof addresses of each joint's x and y rotation (bending)
    torsion_dof: IntArray  # (n,) dof address of each joint's z rotation (twist)
    disk_bodies: IntArray  # (n,) body ids, base to tip
    tip_body: int
    payload_body: int
    imu_site: int
    tendon_length0_m: FloatArray  # (4,) straight-arm tendon lengths
    accel_adr: int  # sensordata address of the accelerometer (3)
    gyro_adr: int  # sensordata address of the gyro (3)
    mocap_ids: dict[str, int]  # slider obstacle id -> mocap index
    joint_stiffness_nm_per_rad: float  # bending, per joint (the ball's spring)
    torsion_stiffness_nm_per_rad: float  # twist, per joint
    joint_damping_nms_per_rad: float  # bending, per joint


def even_bend_quaternion(u: Sequence[float] | FloatArray, joints: int) -> FloatArray:
    """The quaternion ``(w, x, y, z)`` of one of ``joints`` equal joints that together bend the
    chain into the CC arc of ``u`` (paper eq. (1)): ``exp([k / joints]x)``,
    ``k = (-u_1, u_0, 0)`` (rotations about one axis add up)."""
    kx = -float(u[1]) / joints
    ky = float(u[0]) / joints
    angle = math.hypot(kx, ky)
    if angle < 1e-15:
        return np.array([1.0, 0.0, 0.0, 0.0])
    half = 0.5 * angle
    scale = math.sin(half) / angle
    return np.array([math.cos(half), kx * scale, ky * scale, 0.0])


def _f(value: float) -> str:
    return repr(float(value))


def _vec(values: Sequence[float] | FloatArray) -> str:
    return ' '.join(_f(v) for v in values)


def chain_mjcf(
    config: PlantConfig,
    obstacles: Sequence[Obstacle] = (),
    *,
    joint_damping_nms_per_rad: float = 0.0,
    time_s: float = 0.0,
) -> str:
    """The MJCF text of the rig with ``obstacles`` (sliders at their place at ``time_s``)."""
    rig = config.rig
    n = rig.disk_count
    h = rig.arm_length_m / n
    radius = 0.5 * rig.disk_diameter_m
    k_bend = n * rig.bending_stiffness_nm_per_rad
    stop = rig.max_bending_rad / n
    armature = config.chain_joint_armature_kg_m2
    disk_mass = rig.disk_mass_kg + rig.backbone_mass_kg / n
    # a disk about its axis and about a diameter (thin cylinder)
    i_axis = 0.5 * disk_mass * radius * radius
    i_diam = disk_mass * (3.0 * radius * radius + DISK_THICKNESS_M**2) / 12.0
    payload = config.initial_payload_kg
    r_hole = rig.cable_hole_radius_m
    angles = [float(a) for a in rig.cable_angles_rad]

    def holes(j: int) -> str:
        return ''.join(
            f'<site name="hole{c}_{j}" size="0.001" '
            f'pos="{_vec((r_hole * math.cos(a), r_hole * math.sin(a), 0.0))}"/>'
            for c, a in enumerate(angles)
        )

    joint = (
        f'stiffness="{_f(k_bend)}" damping="{_f(joint_damping_nms_per_rad)}" '
        f'armature="{_f(armature)}" limited="true" range="0 {_f(stop)}" '
        # a stiffer stop than MuJoCo's default 20 ms constraint time constant (the chain swung
        # 0.025 rad past it in a graph run); 4 ms is still two steps
        'solreflimit="0.004 1"'
    )
    capsule = (
        f'type="capsule" size="{_f(radius)}" contype="{ARM_GROUP}" conaffinity="0" '
        'group="1" rgba="0.7 0.7 0.75 1"'
    )
    bodies = []
    for j in range(1, n + 1):
        top = 0.0 if j == n else 0.5 * h
        parts = [
            f'<body name="disk{j}" pos="0 0 {_f(h)}">',
            f'<joint name="j{j}" type="ball" pos="0 0 {_f(-0.5 * h)}" {joint}/>',
            f'<inertial pos="0 0 0" mass="{_f(disk_mass)}" '
            f'diaginertia="{_vec((i_diam, i_diam, i_axis))}"/>',
            f'<geom name="link{j}" {capsule} fromto="0 0 {_f(-0.5 * h)} 0 0 {_f(top)}" mass="0"/>',
            f'<geom name="disk{j}" type="cylinder" size="{_f(radius)} {_f(0.5 * DISK_THICKNESS_M)}"'
            ' contype="0" conaffinity="0" mass="0" rgba="0.8 0.8 0.85 1"/>',
            holes(j),
        ]
        bodies.append(''.join(parts))
    payload_body = (
        f'<body name="payload" pos="0 0 {_f(PAYLOAD_OFFSET_M)}">'
        f'<inertial pos="0 0 0" mass="{_f(max(payload, 1e-6))}" diaginertia="1e-6 1e-6 1e-6"/>'
        '</body>'
        '<site name="imu" pos="0 0 0" size="0.004"/>'
    )
    chain = ''.join(bodies) + payload_body + '</body>' * n
    base = f'<geom name="link0" {capsule} fromto="0 0 0 0 0 {_f(0.5 * h)}"/>' + holes(0)
    tendons = ''.join(
        f'<spatial name="cable{c}" width="0.0005">'
        + ''.join(f'<site site="hole{c}_{j}"/>' for j in range(n + 1))
        + '</spatial>'
        for c in range(len(angles))
    )
    actuators = ''.join(
        f'<motor name="pull{c}" tendon="cable{c}" gear="1" ctrllimited="false"/>'
        for c in range(len(angles))
    )
    world_obstacles = []
    for obstacle in obstacles:
        geom = _obstacle_geom(obstacle, time_s)
        if obstacle.slider is None:
            world_obstacles.append(geom)
        else:
            pos, _ = obstacle.state(time_s)
            world_obstacles.append(
                f'<body name="mocap_{obstacle.obstacle_id}" mocap="true" pos="{_vec(pos)}">'
                + geom
                + '</body>'
            )
    gravity = _vec(rig.gravity_m_s2)
    return (
        '<mujoco model="contiro">'
        '<compiler angle="radian"/>'
        f'<option timestep="{_f(config.dt_s)}" gravity="{gravity}" integrator="Euler"/>'
        '<size memory="4M"/>'
        f'<worldbody>{base}{"".join(world_obstacles)}{chain}</worldbody>'
        f'<tendon>{tendons}</tendon>'
        f'<actuator>{actuators}</actuator>'
        '<sensor><accelerometer name="imu_accel" site="imu"/><gyro name="imu_gyro" site="imu"/>'
        '</sensor>'
        '</mujoco>'
    )


def _obstacle_geom(obstacle: Obstacle, time_s: float) -> str:
    """A collision geom of ``obstacle``; static ones in world coordinates, a slider's in its
    mocap body's frame (centred)."""
    shape = obstacle.shape
    common = f'name="obstacle_{obstacle.obstacle_id}" contype="0" conaffinity="{OBSTACLE_GROUP}"'
    colour = 'rgba="0.9 0.3 0.2 0.6"'
    if obstacle.slider is None:
        pos, _ = obstacle.state(time_s)
    else:
        pos = np.zeros(3)
    if isinstance(shape, SphereShape):
        size = _f(shape.radius_m)
        return f'<geom {common} type="sphere" size="{size}" pos="{_vec(pos)}" {colour}/>'
    assert isinstance(shape, CylinderShape)
    mid = pos + np.array([0.0, 0.0, 0.5 * (shape.z_min_m + shape.z_max_m)])
    half = 0.5 * (shape.z_max_m - shape.z_min_m)
    return (
        f'<geom {common} type="cylinder" size="{_f(shape.radius_m)} {_f(half)}" '
        f'pos="{_vec(mid)}" {colour}/>'
    )


def build_chain_model(
    config: PlantConfig, obstacles: Sequence[Obstacle] = (), *, time_s: float = 0.0
) -> ChainModel:
    """Compile the chain; the joints' bending damping (equal on every hinge) gives the first
    bending mode with the cables held the damping ratio ``PlantConfig.chain_damping_ratio``."""
    rig = config.rig
    n = rig.disk_count
    k_bend = n * rig.bending_stiffness_nm_per_rad
    model = mujoco.MjModel.from_xml_string(chain_mjcf(config, obstacles, time_s=time_s))
    layout = _layout(model, config, obstacles, k_bend, 0.0)
    freqs, shapes, mass = _bending_eigen(layout, config, cables_held=True)
    # modal damping of the first mode with equal damping c on every bending hinge:
    # zeta = c |phi|^2 / (2 omega phi^T M phi); the cables' stiffness in that mode has none
    phi = shapes[:, 0]
    omega_1 = 2.0 * math.pi * float(freqs[0])
    damping = (
        2.0 * config.chain_damping_ratio * omega_1 * float(phi @ mass @ phi) / float(phi @ phi)
    )
    model.dof_damping[layout.bend_dof.ravel()] = damping
    model.dof_damping[layout.torsion_dof] = damping / (1.0 + POISSON_RATIO)
    return _layout(model, config, obstacles, k_bend, damping)


def _layout(
    model: mujoco.MjModel,
    config: PlantConfig,
    obstacles: Sequence[Obstacle],
    k_bend: float,
    damping: float,
) -> ChainModel:
    n = config.rig.disk_count

    def jid(name: str) -> int:
        return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name))

    joints = np.array([jid(f'j{j}') for j in range(1, n + 1)])
    dof = model.jnt_dofadr[joints].astype(np.int64)
    bodies = np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f'disk{j}') for j in range(1, n + 1)]
    )
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    accel = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, 'imu_accel')
    gyro = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, 'imu_gyro')
    mocap = {}
    for obstacle in obstacles:
        if obstacle.slider is not None:
            body = mujoco.mj_name2id(
                model, mujoco.mjtObj.mjOBJ_BODY, f'mocap_{obstacle.obstacle_id}'
            )
            mocap[obstacle.obstacle_id] = int(model.body_mocapid[body])
    return ChainModel(
        model=model,
        segment_m=config.rig.arm_length_m / n,
        joint_qpos=model.jnt_qposadr[joints].astype(np.int64),
        bend_dof=np.stack([dof, dof + 1], axis=1),
        torsion_dof=dof + 2,
        disk_bodies=bodies.astype(np.int64),
        tip_body=int(bodies[-1]),
        payload_body=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, 'payload')),
        imu_site=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, 'imu')),
        tendon_length0_m=np.array(data.ten_length, dtype=np.float64),
        accel_adr=int(model.sensor_adr[accel]),
        gyro_adr=int(model.sensor_adr[gyro]),
        mocap_ids=mocap,
        joint_stiffness_nm_per_rad=k_bend,
        torsion_stiffness_nm_per_rad=k_bend / (1.0 + POISSON_RATIO),
        joint_damping_nms_per_rad=damping,
    )


def tendon_jacobian(model: mujoco.MjModel, qpos: FloatArray | None = None) -> FloatArray:
    """``d ten_length / d v`` (ntendon, nv) by central differences along each dof (the ball
    joints' rotation vectors), at ``qpos`` (default the straight chain)."""
    data = mujoco.MjData(model)
    base = model.qpos0.copy() if qpos is None else np.asarray(qpos, dtype=np.float64)
    step = 1e-6
    jac = np.zeros((model.ntendon, model.nv))
    for k in range(model.nv):
        lengths = []
        for sign in (1.0, -1.0):
            data.qpos[:] = base
            direction = np.zeros(model.nv)
            direction[k] = sign
            mujoco.mj_integratePos(model, data.qpos, direction, step)
            mujoco.mj_kinematics(model, data)
            mujoco.mj_tendon(model, data)
            lengths.append(np.array(data.ten_length))
        jac[:, k] = (lengths[0] - lengths[1]) / (2.0 * step)
    return jac


def _bending_eigen(
    chain: ChainModel, config: PlantConfig, cables_held: bool
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Bending frequencies [Hz] (ascending), mode shapes (columns, bending dofs) and the mass
    matrix over the bending dofs of the straight chain (see :func:`linear_modes`)."""
    model = chain.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    nv = model.nv
    mass = np.zeros((nv, nv))
    mujoco.mj_fullM(model, data, mass)
    stiffness = np.diag(model.jnt_stiffness[model.dof_jntid].astype(np.float64))
    if cables_held:
        jac = tendon_jacobian(model)
        stiffness += config.rig.cable_stiffness_n_per_m * jac.T @ jac
    bend = np.sort(chain.bend_dof.ravel())
    sub = np.ix_(bend, bend)
    eig, vectors = np.linalg.eig(np.linalg.solve(mass[sub], stiffness[sub]))
    order = np.argsort(eig.real)
    freqs: FloatArray = np.sqrt(np.abs(eig.real[order])) / (2.0 * math.pi)
    shapes: FloatArray = vectors.real[:, order]
    bend_mass: FloatArray = mass[sub]
    return freqs, shapes, bend_mass


def linear_modes(chain: ChainModel, config: PlantConfig, *, cables_held: bool = True) -> FloatArray:
    """Undamped bending frequencies [Hz], ascending, of the straight chain (gravity's
    geometric stiffness left out; torsion, uncoupled when straight, left out): joint springs
    ``K`` (plus ``k_c J_t^T J_t``, every cable held at its pretension, if ``cables_held``),
    ``M`` from MuJoCo at ``q = 0``."""
    return _bending_eigen(chain, config, cables_held)[0]
