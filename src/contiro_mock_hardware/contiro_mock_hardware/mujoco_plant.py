"""The mock's multibody plant: the rig's disk chain and cables in MuJoCo, the MX-64 servos of
the CC plant (ROS-free).

Same interface as :class:`~contiro_mock_hardware.plant.Plant` (both are ``PlantBase``), so the
emulators, ground truth, faults and /clock run on either. The arm is the chain of
``mujoco_model.py`` (12 disks on elastic 3-hinge joints, 4 spatial tendons, contacts); the
servos, cables and capstan friction are ``kernels.servo_substeps``, the very model the CC plant
uses, driven by the tendons' path changes instead of ``A u``. Per 1 ms step:
``kernels.chain_forces`` (servos over the step, tendon pulls, backbone hardening, random and
scripted disturbances) and one ``mj_step`` (semi-implicit Euler with the joint damping
implicit; it releases the GIL, so the emulator threads run meanwhile).

What the CC world calls the state, read off the chain:

- ``u``: the bending vector of the tip tangent ``t = R e_z``: ``theta = atan2(|t_xy|, t_z)``
  along ``t_xy`` (the CC arm's tip has exactly that tangent); ``du`` from the tip's angular
  velocity. The encoders read this ``u`` (as the rig's 12-bit encoders read the bending).
- ``w``: the tip's offset from the CC arc of that ``u``, in the CC tip frame's x/y (what the
  CC plant's flexible mode is); it includes every flexible mode and the chain's own
  discretisation (< 0.1 mm at 0.3 rad).
- the IMU: MuJoCo's accelerometer (specific force) and gyro at the tip disk's centre, tip
  frame; the backbone points: base, each joint and each disk (2 n + 1 points).

MuJoCo computes positions and sensors at the start of a step, so the kinematic outputs and the
IMU refer to the state one 1 ms step before :attr:`time_s` (the servo readings do not).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from contiro_mock_hardware import kernels
from contiro_mock_hardware.disturbances import DisturbanceSchedule, PayloadStep
from contiro_mock_hardware.mujoco_model import ChainModel, build_chain_model, even_bend_quaternion
from contiro_mock_hardware.obstacles import Obstacle, ObstacleField
from contiro_mock_hardware.plant import (
    FloatArray,
    PlantBase,
    PlantConfig,
    _Params,
    _ServoLike,
    _ServoView,
    servo_constants,
)
from contiro_model.kinematics import tip_position, tip_rotation, validate_bending_vector

__all__ = ['MujocoPlant', 'bending_from_tangent']

SLIDER_UPDATE_STEPS = 2  # steps between two placements of the slider obstacles' mocap bodies


def bending_from_tangent(tangent: FloatArray) -> FloatArray:
    """The CC bending vector (2,) [rad] whose tip tangent is ``tangent`` (3,)."""
    rho = math.hypot(float(tangent[0]), float(tangent[1]))
    theta = math.atan2(rho, float(tangent[2]))
    if rho < 1e-12:
        return np.zeros(2)
    return np.array([tangent[0], tangent[1]]) * (theta / rho)


def _bending_rate(tangent: FloatArray, tangent_rate: FloatArray) -> FloatArray:
    """d/dt of :func:`bending_from_tangent` (2,) [rad/s]."""
    sx, sy, tz = float(tangent[0]), float(tangent[1]), float(tangent[2])
    dx, dy, dz = float(tangent_rate[0]), float(tangent_rate[1]), float(tangent_rate[2])
    rho = math.hypot(sx, sy)
    if rho < 1e-9:  # straight: u ~ t_xy
        return np.array([dx, dy])
    theta = math.atan2(rho, tz)
    drho = (sx * dx + sy * dy) / rho
    dtheta = (drho * tz - rho * dz) / (rho * rho + tz * tz)
    ratio = theta / rho
    dratio = (dtheta - ratio * drho) / rho
    return np.array([dx * ratio + sx * dratio, dy * ratio + sy * dratio])


class MujocoPlant(PlantBase):
    """The rig on MuJoCo: ``MujocoPlant(config, seed)``, then as :class:`Plant`."""

    def __init__(self, config: PlantConfig, seed: int = 0) -> None:
        if not config.flex_mode_enabled:
            raise ValueError(
                'the MuJoCo chain has all its bending modes; flex_mode_enabled=False is the CC '
                "plant's rigid arm (physics: cc)"
            )
        self._config = config
        self._rig = config.rig
        self._seed = int(seed)
        self._compiled = True
        self._obstacles = ObstacleField()
        self._disturbances = DisturbanceSchedule()
        self._state_cache = None
        n = self._rig.disk_count
        self._consts = servo_constants(config)
        self._hardening = n * n * config.bending_stiffness_cubic_per_rad2
        self._k_servos = np.zeros((4, kernels.SERVO_FIELDS))
        self._servos: list[_ServoLike] = [_ServoView(self._k_servos[i]) for i in range(4)]
        self._k_params = np.zeros(kernels.PARAM_SIZE)
        self._k_out = np.zeros(kernels.OUT_SIZE)
        self._k_work = np.zeros(kernels.CHAIN_WORK_SIZE)
        self._random_torque = np.zeros(2)
        self._forces = (np.zeros((0, 5)), np.zeros((0, 5)), np.zeros((0, 7)))
        self._forces_revision = -1
        self._t = 0.0
        # the CC kernel's IMU call gives the CC tip Jacobian at u (scratch, reused)
        self._imu_q = np.zeros(4)
        self._imu_zeros = np.zeros(4)
        self._imu_g = np.asarray(self._rig.gravity_m_s2, dtype=np.float64)
        self._imu_out = np.zeros(kernels.IMU_OUT_SIZE)
        self._build()
        self.reset()
        # compile (first start on a machine) or load the cached kernel now, not in the first
        # step the emulators wait on; then start again from the reset state
        self._advance_block(1, config.dt_s)
        self.reset()

    # ------------------------------------------------------------------ model
    def _build(self) -> None:
        """(Re)compile the chain for the current obstacles, keeping the state."""
        previous = getattr(self, '_data', None)
        chain = build_chain_model(self._config, self._obstacles.obstacles, time_s=self._t)
        self._chain: ChainModel = chain
        model = chain.model
        data = mujoco.MjData(model)
        if previous is not None:
            data.qpos[:] = previous.qpos
            data.qvel[:] = previous.qvel
            data.time = previous.time
        self._model = model
        self._data = data
        # views into MjData's buffers, handed to the kernel every step (no per-step lookups)
        self._ten_length = data.ten_length
        self._ten_velocity = data.ten_velocity
        self._tip_xmat = data.xmat[chain.tip_body]
        self._qpos = data.qpos
        self._ctrl = data.ctrl
        self._qfrc = data.qfrc_applied
        self._tip_xfrc = data.xfrc_applied[chain.tip_body]
        self._stiffness0 = model.jnt_stiffness.copy()
        self._damping0 = model.dof_damping.copy()
        self._mass0 = model.body_mass.copy()
        self._sliders = [o for o in self._obstacles.obstacles if o.slider is not None]
        if previous is not None:
            self._apply_params()
        mujoco.mj_forward(model, data)

    @property
    def chain(self) -> ChainModel:
        """The compiled chain (model and addresses)."""
        return self._chain

    @property
    def model(self) -> mujoco.MjModel:
        """The MuJoCo model (read it; the plant owns it)."""
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo data (read it; the plant owns it)."""
        return self._data

    def _add(self, obstacle: Obstacle) -> None:
        super()._add(obstacle)
        self._build()

    def remove_obstacle(self, obstacle_id: str) -> None:
        """Remove an obstacle by id (the chain is recompiled without its geom)."""
        super().remove_obstacle(obstacle_id)
        self._build()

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
        """Reset to the evenly bent chain of ``u`` (``mujoco_model.even_bend_quaternion``) moving at
        ``du`` (every joint at ``du / n``),
        servos off, cool, no errors; ``w`` and ``dw`` must be zero (the chain's flexible state
        is its own). ``servo_angles_rad`` default: the angles at which every cable carries its
        pretension on the chain's tendon lengths."""
        arrays = {}
        for name, value in (('u', u), ('du', du), ('w', w), ('dw', dw)):
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape != (2,) or not np.all(np.isfinite(arr)):
                raise ValueError(f'{name} must be 2 finite numbers, got {value!r}')
            arrays[name] = arr
        if np.any(arrays['w'] != 0.0) or np.any(arrays['dw'] != 0.0):
            raise ValueError('the MuJoCo plant starts with w = dw = 0 (an evenly bent chain)')
        validate_bending_vector(arrays['u'], self._rig.max_bending_rad)
        q0: FloatArray | None = None
        if servo_angles_rad is not None:
            q0 = np.asarray(servo_angles_rad, dtype=np.float64)
            if q0.shape != (4,) or not np.all(np.isfinite(q0)):
                raise ValueError(f'servo_angles_rad must be 4 finite numbers, got {q0!r}')
        if not math.isfinite(time_s):
            raise ValueError('time_s must be finite')
        model, data = self._model, self._data
        mujoco.mj_resetData(model, data)
        n = self._rig.disk_count
        chain = self._chain
        quaternion = even_bend_quaternion(arrays['u'], n)
        for address in chain.joint_qpos:
            data.qpos[address : address + 4] = quaternion
        # the rate: every joint at du / n (first order in the per-joint angle)
        data.qvel[chain.bend_dof[:, 0]] = -arrays['du'][1] / n
        data.qvel[chain.bend_dof[:, 1]] = arrays['du'][0] / n
        data.time = float(time_s)
        self._t = float(time_s)
        if q0 is None:
            # the chain's own tendon lengths, not the CC map: its chords make every cable up to
            # ~1 mm shorter than eq. (3) says, 10 x the pretension's 0.1 mm stretch
            mujoco.mj_kinematics(model, data)
            mujoco.mj_tendon(model, data)
            q0 = -(self._ten_length - chain.tendon_length0_m) / self._rig.pulley_radius_m
        sv = self._k_servos
        sv[:] = 0.0
        sv[:, kernels.S_MODE] = kernels.MODE_OFF
        sv[:, kernels.S_Q] = q0
        sv[:, kernels.S_GOAL] = q0
        sv[:, kernels.S_TEMP] = self._config.ambient_temperature_degc
        self._params = _Params(payload_kg=self._config.initial_payload_kg)
        self._apply_params()
        self._random_torque[:] = 0.0
        self._rng = np.random.default_rng(self._seed)
        self._k_out[:] = 0.0
        mujoco.mj_forward(model, data)
        self._state_cache = None
        self._initial_tensions()

    def _initial_tensions(self) -> None:
        """Cable tensions of the reset state (no friction), as the CC plant reports them."""
        rig = self._rig
        e0 = self._config.zero_stretch_m
        dl = self._ten_length - self._chain.tendon_length0_m
        stretch = rig.pulley_radius_m * self._k_servos[:, kernels.S_Q] + dl + e0
        tension = np.maximum(0.0, rig.cable_stiffness_n_per_m * stretch)
        k = kernels
        for start in (k.O_TENSION, k.O_TENSION_SERVO, k.O_TENSION_TIP):
            self._k_out[start : start + 4] = tension

    def _apply_params(self) -> None:
        """The current parameters into the model and the kernel's array."""
        p = self._params
        model, chain = self._model, self._chain
        model.jnt_stiffness[:] = self._stiffness0 * p.stiffness_scale
        model.dof_damping[:] = self._damping0 * p.damping_scale
        model.body_mass[chain.disk_bodies] = self._mass0[chain.disk_bodies] * p.mass_scale
        model.body_mass[chain.payload_body] = max(p.payload_kg, 1e-6)
        kp = self._k_params
        kp[kernels.P_PAYLOAD] = p.payload_kg
        kp[kernels.P_STIFFNESS] = p.stiffness_scale
        kp[kernels.P_DAMPING] = p.damping_scale
        kp[kernels.P_MASS] = p.mass_scale
        kp[kernels.P_FRICTION] = p.friction_scale

    def _apply_events(self, t: float) -> None:
        for event in self._disturbances.due(t):
            if isinstance(event, PayloadStep):
                self._params.payload_kg = event.payload_kg
            else:
                self._params.stiffness_scale = event.stiffness_scale
                self._params.damping_scale = event.damping_scale
                self._params.mass_scale = event.mass_scale
                self._params.friction_scale = event.friction_scale
            self._apply_params()

    # ------------------------------------------------------------------ integration
    def _advance_block(self, n: int, dt: float) -> None:
        self._state_cache = None
        model, data = self._model, self._data
        model.opt.timestep = dt
        sched = self._disturbances
        if sched.revision != self._forces_revision:
            self._forces = self._force_arrays()
            self._forces_revision = sched.revision
        impulses, windows, sinusoids = self._forces
        chain = self._chain
        noise = (
            self._rng.standard_normal((n, 2))
            if self._config.disturbance_torque_std_nm > 0.0
            else None
        )
        step = mujoco.mj_step
        forces = kernels.chain_forces
        for k in range(n):
            t = data.time
            if k % SLIDER_UPDATE_STEPS == 0:
                # a slider moves <= 0.5 mm per step: placed at the middle of each pair of steps
                # (its position in Python every step cost ~3 % of a core in the paced mock)
                for obstacle in self._sliders:
                    position, _ = obstacle.state(t + 0.5 * SLIDER_UPDATE_STEPS * dt)
                    data.mocap_pos[chain.mocap_ids[obstacle.obstacle_id]] = position
            n0, n1 = (float(noise[k, 0]), float(noise[k, 1])) if noise is not None else (0.0, 0.0)
            forces(
                t,
                dt,
                self._ten_length,
                chain.tendon_length0_m,
                self._ten_velocity,
                self._tip_xmat,
                self._qpos,
                chain.joint_qpos,
                chain.bend_dof,
                chain.torsion_dof,
                chain.joint_stiffness_nm_per_rad,
                chain.torsion_stiffness_nm_per_rad,
                self._hardening,
                self._k_servos,
                self._consts,
                self._k_params,
                self._random_torque,
                n0,
                n1,
                impulses,
                windows,
                sinusoids,
                self._k_out,
                self._k_work,
                self._ctrl,
                self._qfrc,
                self._tip_xfrc,
            )
            step(model, data)
        self._t = float(data.time)

    # ------------------------------------------------------------------ outputs
    def _tip_tangent_and_rate(self) -> tuple[FloatArray, FloatArray]:
        rot = self._tip_xmat.reshape(3, 3)
        tangent = rot[:, 2].copy()
        velocity = np.zeros(6)
        mujoco.mj_objectVelocity(
            self._model, self._data, mujoco.mjtObj.mjOBJ_BODY, self._chain.tip_body, velocity, 0
        )
        return tangent, np.cross(velocity[:3], tangent)

    @property
    def u(self) -> FloatArray:
        """Bending vector of the tip tangent (2,) [rad]."""
        return bending_from_tangent(self._tip_xmat.reshape(3, 3)[:, 2])

    @property
    def du(self) -> FloatArray:
        """Rate of :attr:`u` (2,) [rad/s]."""
        tangent, rate = self._tip_tangent_and_rate()
        return _bending_rate(tangent, rate)

    @property
    def w(self) -> FloatArray:
        """Tip offset from the CC arc of :attr:`u` (2,) [m], CC tip frame x/y."""
        u = self.u
        length = self._rig.arm_length_m
        offset = self._data.xpos[self._chain.tip_body] - tip_position(u, length)
        out: FloatArray = tip_rotation(u, length)[:, :2].T @ offset
        return out

    @property
    def dw(self) -> FloatArray:
        """Rate of :attr:`w` (2,) [m/s] (the tip velocity less the CC arc's, CC frame)."""
        u = self.u
        length = self._rig.arm_length_m
        h = 1e-6
        du = self.du
        arc_velocity = (tip_position(u + h * du, length) - tip_position(u - h * du, length)) / (
            2.0 * h
        )
        velocity = np.zeros(6)
        mujoco.mj_objectVelocity(
            self._model, self._data, mujoco.mjtObj.mjOBJ_BODY, self._chain.tip_body, velocity, 0
        )
        out: FloatArray = tip_rotation(u, length)[:, :2].T @ (velocity[3:] - arc_velocity)
        return out

    def tip_pose(self) -> tuple[FloatArray, FloatArray]:
        """Tip disk centre (3,) [m] and tip rotation (3, 3), world frame."""
        pos = self._data.xpos[self._chain.tip_body].copy()
        return pos, self._tip_xmat.reshape(3, 3).copy()

    def _imu(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Specific force (3,), angular rate (3,) (MuJoCo's accelerometer and gyro, tip
        frame), the CC tip Jacobian w.r.t. ``u`` (3, 2) at :attr:`u` and the tip rotation."""
        sensors = self._data.sensordata
        chain = self._chain
        specific = np.array(sensors[chain.accel_adr : chain.accel_adr + 3])
        rate = np.array(sensors[chain.gyro_adr : chain.gyro_adr + 3])
        q = self._imu_q
        q[:2] = self.u
        out = self._imu_out
        kernels.imu(q, self._imu_zeros, self._imu_zeros, self._rig.arm_length_m, self._imu_g, out)
        jac: FloatArray = out[6:12].reshape(3, 2).copy()
        return specific, rate, jac, self._tip_xmat.reshape(3, 3).copy()

    def backbone_points(self) -> FloatArray:
        """Base, every joint and every disk centre (2 n + 1, 3) [m], base to tip."""
        data, chain = self._data, self._chain
        centres = data.xpos[chain.disk_bodies]
        # the joint sits half a segment below the disk along the disk's own axis
        rot = data.xmat[chain.disk_bodies].reshape(-1, 3, 3)
        axes = rot[:, :, 2]
        joints = centres - 0.5 * chain.segment_m * axes
        points = np.empty((2 * centres.shape[0] + 1, 3))
        points[0] = 0.0
        points[1::2] = joints
        points[2::2] = centres
        return points

    def contact_count(self) -> int:
        """Contacts MuJoCo resolves now (arm capsules against obstacles)."""
        return int(self._data.ncon)

    def _truth_points(self) -> FloatArray:
        return self.backbone_points()

    def _tip_velocity(self, jac: FloatArray, rot: FloatArray) -> FloatArray:
        velocity = np.zeros(6)
        mujoco.mj_objectVelocity(
            self._model, self._data, mujoco.mjtObj.mjOBJ_BODY, self._chain.tip_body, velocity, 0
        )
        return velocity[3:].copy()

    def _tensions(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        k = kernels
        out = self._k_out
        return (
            out[k.O_TENSION : k.O_TENSION + 4].copy(),
            out[k.O_TENSION_SERVO : k.O_TENSION_SERVO + 4].copy(),
            out[k.O_TENSION_TIP : k.O_TENSION_TIP + 4].copy(),
        )

    def _tip_force_n(self) -> FloatArray:
        return self._k_out[kernels.O_TIP_FORCE : kernels.O_TIP_FORCE + 3].copy()
