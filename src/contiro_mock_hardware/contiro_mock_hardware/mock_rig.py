"""The mock rig: the plant coupled to its device emulators, a scenario and fault injection.

ROS-free. The mock node owns one :class:`MockRig` and calls :meth:`MockRig.advance_to` from its
physics thread; everything the drivers see goes through the emulated ports
(``interface='serial'``), or the node reads :meth:`MockRig.plant` directly and publishes the
driver topics itself (``interface='topics'``).

Coupling per physics tick (1 kHz by default):
- Dynamixel bus -> plant: each servo's control-table command (torque enable, operating mode,
  goal current or goal position) becomes the plant servo's command; the plant's measured shaft
  angle, velocity, current and temperature go back into the present-value registers; a plant
  hardware alarm (overload, overheating) trips the emulated servo's alarm, and a reboot of the
  emulated servo clears the plant's.
- GY-95T: specific force and angular rate at the tip, orientation of the tip frame.
- HC-SR04 board: the plant's cone range along the tip z axis.
- Encoder board: each channel measures its cable's displacement at the base on an idler of
  the pulley's radius, i.e. the same angle convention as the servo (q = -dl / r_pulley), but
  without the servo side's cable stretch and backlash.
"""

from __future__ import annotations

import gc
import math
import random
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from contiro_mock_hardware.dynamixel_bus import (
    DynamixelBus,
    DynamixelBusEmulator,
    OutputState,
    ServoCommand,
)
from contiro_mock_hardware.dynamixel_tables import HARDWARE_ERROR_KINDS, OperatingMode
from contiro_mock_hardware.gy95t_emulator import Gy95tEmulator, ImuPhysicalState
from contiro_mock_hardware.line_noise import LineNoise
from contiro_mock_hardware.obstacles import SliderMotion
from contiro_mock_hardware.plant import Plant, PlantBase, PlantConfig, ServoMode
from contiro_mock_hardware.pty_device import FaultConfig, PtyDevice
from contiro_mock_hardware.sensor_board_emulator import (
    EmulatorBinding,
    EncoderBoardEmulator,
    EncoderPhysicalState,
    SonarBoardEmulator,
    SonarPhysicalState,
)
from contiro_model import cables
from contiro_model.kinematics import quaternion_xyzw_from_rotation
from contiro_model.rig import RigParameters

DEVICES = ('dynamixel', 'gy95t', 'sonar', 'encoders')
SENSOR_DEVICES = ('gy95t', 'sonar', 'encoders')
#: Baud rate of each sensor line when none is configured (the drivers' default, 115200 8N1).
DEFAULT_LINE_BAUD = 115_200
MAX_STALL_S = 600.0  # longest ``stall`` a command may ask for [s]

# Dynamixel 2.0 Hardware Error Status bits (the plant's alarms) -> emulator alarm kinds.
_ALARM_KINDS = {int(p2_bit): kind for kind, (_p1_bit, p2_bit) in HARDWARE_ERROR_KINDS.items()}


@dataclass(frozen=True)
class StaticObstacle:
    obstacle_id: str
    kind: str  # 'cylinder' (vertical, from the base plane) or 'sphere'
    position_m: tuple[float, float, float]  # cylinder: axis x, y (z ignored); sphere: centre
    diameter_m: float


@dataclass(frozen=True)
class SliderObstacle:
    obstacle_id: str
    origin_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    travel_m: tuple[float, float]  # s_min, s_max along the axis
    speed_m_s: float
    profile: str  # constant | back_and_forth | stop_and_go
    start_m: float | None = None
    start_time_s: float = 0.0


@dataclass(frozen=True)
class Scenario:
    static: tuple[StaticObstacle, ...] = ()
    sliders: tuple[SliderObstacle, ...] = ()
    initial_u: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class FaultEvent:
    """One fault command and its outcome.

    ``stamp_ns``: the rig's event clock (the node's ROS clock) read the moment the fault took
    effect (or was refused); ``applied`` False: refused, ``detail`` says why; ``values``: what
    was done, as (key, value) strings."""

    command: str
    applied: bool
    detail: str
    values: tuple[tuple[str, str], ...]
    stamp_ns: int


@dataclass(frozen=True)
class ServoOutputs:
    """Every servo's :class:`OutputState` after a change, and when that change was applied
    (the rig's event clock, read in the thread that applied it: the bus server's for a host
    write). ``changed`` is the index of the servo that changed (-1: the initial state)."""

    stamp_ns: int
    states: tuple[OutputState, ...]
    changed: int


@dataclass
class EmulatorSet:
    """The four emulated ports (serial interface only)."""

    bus: DynamixelBus
    bus_server: DynamixelBusEmulator
    imu: EmulatorBinding[ImuPhysicalState]
    sonar: EmulatorBinding[SonarPhysicalState]
    encoders: EmulatorBinding[EncoderPhysicalState]
    imu_emulator: Gy95tEmulator
    sonar_emulator: SonarBoardEmulator
    encoder_emulator: EncoderBoardEmulator
    devices: dict[str, PtyDevice] = field(default_factory=dict)


class MockRig:
    """Plant + emulators + scenario, advanced in fixed physics steps; thread-safe."""

    def __init__(
        self,
        rig: RigParameters,
        scenario: Scenario,
        *,
        serial: bool,
        device_dir: str | Path = '/tmp/contiro',
        dynamixel_model: int = 311,
        physics_step_s: float = 1e-3,
        flex_mode: bool = True,
        seed: int = 0,
        compiled_plant: bool = True,
        physics: str = 'cc',
        event_clock_ns: Callable[[], int] = time.time_ns,
        line_baud: Mapping[str, int] | None = None,
    ) -> None:
        """``event_clock_ns``: stamps fault events and servo output changes (the node passes its
        ROS clock). ``line_baud``: baud of each sensor line (``gy95t``, ``sonar``,
        ``encoders``; default 115200), the rate ``noise`` sends at. ``physics``: ``cc``
        (the constant-curvature plant, the controllers' model family; ``compiled_plant=False``
        runs its numpy oracle) or ``mujoco`` (the disk chain of ``mujoco_plant``)."""
        self.rig = rig
        self.seed = seed
        self._event_clock_ns = event_clock_ns
        baud = dict.fromkeys(SENSOR_DEVICES, DEFAULT_LINE_BAUD)
        for name, value in (line_baud or {}).items():
            if name not in baud:
                raise ValueError(f'line_baud: unknown sensor line {name!r}')
            if int(value) <= 0:
                raise ValueError(f'line_baud[{name}] must be positive, got {value}')
            baud[name] = int(value)
        self.line_baud = baud
        #: /camera/obstacles runs (the ``camera off|on`` fault); read by the node.
        self.camera_enabled = True
        self.line_noise = LineNoise()
        # servo outputs as the bus sees them; written from the bus thread under _watch_lock
        self._watch_lock = threading.Lock()
        self._outputs: list[OutputState] = []
        self._outputs_stamp_ns = event_clock_ns()
        self.output_changes: deque[ServoOutputs] = deque(maxlen=1000)
        #: called (from the thread that changed it, no lock of the rig held) after every
        #: servo output change; the node wakes its publisher with it
        self.on_output_change: Callable[[], None] | None = None
        overrides: dict[str, object] = {'dt_s': physics_step_s}
        if not flex_mode:
            overrides['flex_mode_enabled'] = False  # the mode frozen at zero: a rigid CC arm
        config = PlantConfig.from_rig(rig, **overrides)
        self.physics = physics
        self.plant: PlantBase
        if physics == 'mujoco':
            if not compiled_plant:
                raise ValueError("compiled_plant=False is the CC plant's oracle (physics: cc)")
            if not flex_mode:
                raise ValueError("flex_mode=False is the CC plant's rigid arm (physics: cc)")
            from contiro_mock_hardware.mujoco_plant import MujocoPlant

            self.plant = MujocoPlant(config, seed=seed)
        elif physics == 'cc':
            self.plant = Plant(config, seed=seed, compiled=compiled_plant)  # False: numpy oracle
        else:
            raise ValueError(f"physics must be 'mujoco' or 'cc', got {physics!r}")
        self.plant.reset(u=scenario.initial_u)
        self.lock = threading.RLock()
        self._torque_constant = self.plant.config.servo_torque_constant_nm_per_a
        self._apply_scenario(scenario)
        self.emulators: EmulatorSet | None = None
        self._alarm_forwarded = [False] * 4
        self.servo_sync_period_s = 2.0 * physics_step_s
        self._next_servo_sync_s = 0.0
        self._next_due_s = {'gy95t': 0.0, 'sonar': 0.0, 'encoders': 0.0, 'poll': 0.0}
        # frames handed to each emulator when due (its own schedule then sends them)
        self.frames_served = {'gy95t': 0, 'sonar': 0, 'encoders': 0}
        self._last_command: list[object] = [None] * 4  # the bus command last applied per servo
        self._last_imu = ImuPhysicalState()
        self._last_sonar = SonarPhysicalState()
        self._last_encoders = EncoderPhysicalState()
        if serial:
            # Once a port exists a host may talk to it, and the bus emulator's thread must answer
            # within the SDK's ~30 ms: freeze what start-up allocated (numba, numpy, rclpy) out
            # of the collector's reach first, so no later full collection walks it with the GIL
            # held (one took ~70 ms and timed out the first pings).
            gc.collect()
            gc.freeze()
            self.emulators = self._make_emulators(Path(device_dir), dynamixel_model, seed)
            with self._watch_lock:
                self._outputs = self.emulators.bus.watch(self._on_output)

    # ------------------------------------------------------------------ set-up
    def _apply_scenario(self, scenario: Scenario) -> None:
        for obstacle in scenario.static:
            if obstacle.kind == 'cylinder':
                self.plant.add_static_cylinder(
                    obstacle.obstacle_id, obstacle.position_m[:2], obstacle.diameter_m
                )
            elif obstacle.kind == 'sphere':
                self.plant.add_static_sphere(
                    obstacle.obstacle_id, obstacle.position_m, obstacle.diameter_m
                )
            else:
                raise ValueError(f'obstacle {obstacle.obstacle_id}: unknown kind {obstacle.kind!r}')
        for slider in scenario.sliders:
            motion = SliderMotion(
                origin_m=slider.origin_m,
                axis=slider.axis,
                s_min_m=slider.travel_m[0],
                s_max_m=slider.travel_m[1],
                speed_m_s=slider.speed_m_s,
                profile=slider.profile,  # type: ignore[arg-type]
                s0_m=slider.start_m,
                t0_s=slider.start_time_s,
            )
            self.plant.add_slider_obstacle(slider.obstacle_id, motion)

    def _make_emulators(self, device_dir: Path, model: int, seed: int) -> EmulatorSet:
        devices = {name: PtyDevice(name, device_dir) for name in DEVICES}
        bus = DynamixelBus(model_number=model, ids=self.rig.servo_ids, return_delay_time=0)
        # The server blocks in poll() on the pty until the host writes; the interval only
        # bounds how long a stop waits, so it need not wake the thread 200 times a second.
        server = DynamixelBusEmulator(
            bus, devices['dynamixel'], honour_return_delay=True, poll_interval_s=0.05
        )
        for name in ('gy95t', 'sonar', 'encoders'):
            devices[name].open()
        imu_emulator = Gy95tEmulator(self.rig, seed=seed + 1)
        sonar_emulator = SonarBoardEmulator(self.rig, seed=seed + 2)
        encoder_emulator = EncoderBoardEmulator(self.rig)
        server.start()
        return EmulatorSet(
            bus,
            server,
            EmulatorBinding(devices['gy95t'], imu_emulator),
            EmulatorBinding(devices['sonar'], sonar_emulator),
            EmulatorBinding(devices['encoders'], encoder_emulator),
            imu_emulator,
            sonar_emulator,
            encoder_emulator,
            devices,
        )

    # ------------------------------------------------------------------ stepping
    def advance_to(self, t_s: float) -> None:
        """Step the plant up to ``t_s``; the bus registers follow every ``servo_sync_period_s``,
        and each sensor emulator is served when its next frame is due.

        The plant runs in one compiled call from one device I/O point (a servo sync, a sensor
        frame or a host poll falling due) to the next, and frames that fall due inside a long
        advance are served at their sim time, each one (so a late pass slows the sensor streams
        with the sim clock instead of losing their frames)."""
        with self.lock:
            plant = self.plant
            dt = plant.config.dt_s
            emulators = self.emulators
            if emulators is None:
                plant.steps(max(0, math.floor((t_s - plant.time_s) / dt + 0.5)))
                return
            due = self._next_due_s
            while plant.time_s + 0.5 * dt <= t_s:
                if plant.time_s >= self._next_servo_sync_s - 0.5 * dt:
                    self._sync_servos()
                    self._next_servo_sync_s += self.servo_sync_period_s
                horizon = min(t_s, self._next_servo_sync_s, *due.values())
                plant.steps(max(1, math.floor((horizon - plant.time_s) / dt + 0.5)))
                if plant.time_s < t_s and min(due.values()) <= plant.time_s:
                    self._serve_sensors(plant.time_s)
            # A sync falling due at the end of this advance is done now, not at the start of
            # the next pass: the physics thread sleeps until the next I/O point, so the
            # registers would otherwise lag a whole sync period.
            if plant.time_s >= self._next_servo_sync_s - 0.5 * dt:
                self._sync_servos()
                self._next_servo_sync_s += self.servo_sync_period_s
            self._serve_sensors(max(plant.time_s, t_s))

    def next_due_s(self) -> float:
        """Sim time [s] of the next device I/O point: a servo-register sync, a sensor frame or
        a host-command poll (serial interface); without emulators nothing is due on the sim
        clock, and one servo-sync period ahead is returned so a caller still keeps the plant
        fresh for the topics it publishes. The physics thread sleeps until then: between two
        I/O points nobody can observe the plant's steps."""
        with self.lock:
            if self.emulators is None:
                return self.plant.time_s + self.servo_sync_period_s
            due = self._next_due_s
            return min(
                self._next_servo_sync_s, due['gy95t'], due['sonar'], due['encoders'], due['poll']
            )

    def _sync_servos(self) -> None:
        assert self.emulators is not None
        plant = self.plant
        measured = plant.servo_measurements()
        for index, servo in enumerate(self.emulators.bus.servos):
            angle, velocity, current, temperature, plant_error = measured[index]
            servo_alarm = servo.hardware_error_status or servo.p1_alarm_bits
            if plant_error and not self._alarm_forwarded[index]:
                for bit, kind in _ALARM_KINDS.items():
                    if plant_error & bit:
                        servo.inject_hardware_error(kind)
                self._alarm_forwarded[index] = True
            elif self._alarm_forwarded[index] and not servo_alarm:
                plant.reboot_servo(index)  # the emulated servo was rebooted (or reset)
                self._alarm_forwarded[index] = False
                self._last_command[index] = None
            command = servo.command()
            if command is not self._last_command[index]:  # the bus caches it until a write
                self._apply_command(index, command)
                self._last_command[index] = command
            servo.set_measured(
                position_rad=angle,
                velocity_rad_s=velocity,
                current_a=current,
                temperature_c=temperature,
            )

    def _apply_command(self, index: int, command: ServoCommand) -> None:
        plant = self.plant
        if not command.torque_enabled:
            plant.set_servo_command(index, ServoMode.OFF)
        elif command.operating_mode == OperatingMode.CURRENT:
            torque = command.goal_current_a * self._torque_constant
            plant.set_servo_command(index, ServoMode.TORQUE, torque)
        elif command.operating_mode in (
            OperatingMode.POSITION,
            OperatingMode.EXTENDED_POSITION,
            OperatingMode.CURRENT_BASED_POSITION,
        ):
            plant.set_servo_command(index, ServoMode.POSITION, command.goal_position_rad)
        else:
            plant.set_servo_command(index, ServoMode.OFF)

    def _serve_sensors(self, now: float) -> None:
        """Give each emulator the physical state when its next frame is due (computing the
        IMU and sonar state costs more than the plant step, so it is done only then); the
        emulator's own schedule then decides the frame.

        ``now`` is the time asked for, not the plant's: the plant moves in whole 1 ms steps, and
        judging due frames by its clock put up to a step of jitter on frames a real board's
        clock sends evenly; the state is the newest step's (at most half a step old). A frame
        due at ``now`` to within ``_DUE_SLACK_S`` is due: the due times are sums of periods,
        and a frame due exactly at the end of a lockstep step must fall in that step on every
        run, not in the next one when the sum rounds up.
        """
        emulators = self.emulators
        assert emulators is not None
        due = self._next_due_s
        served = self.frames_served
        if now >= due['gy95t'] - _DUE_SLACK_S:
            specific, rate, rotation = self.plant.imu_frame()
            self._last_imu = ImuPhysicalState(
                specific_force_m_s2=tuple(specific),
                angular_rate_rad_s=tuple(rate),
                orientation_wxyz=tuple(rotation_to_wxyz(rotation)),
            )
            emulators.imu.step(now, self._last_imu)
            served['gy95t'] += 1
            due['gy95t'] = _next(due['gy95t'], now, 1.0 / emulators.imu_emulator.rate_hz)
        if now >= due['sonar'] - _DUE_SLACK_S:
            distance = self.plant.sonar_range_m()
            self._last_sonar = SonarPhysicalState(
                distance_m=math.inf if distance is None else distance
            )
            emulators.sonar.step(now, self._last_sonar)
            served['sonar'] += 1
            due['sonar'] = _next(due['sonar'], now, emulators.sonar_emulator.period_s)
        if now >= due['encoders'] - _DUE_SLACK_S:
            self._last_encoders = EncoderPhysicalState(angles_rad=tuple(self.encoder_angles_rad()))
            emulators.encoders.step(now, self._last_encoders)
            served['encoders'] += 1
            due['encoders'] = _next(due['encoders'], now, emulators.encoder_emulator.period_s)
        # Host commands (rate changes, SET_PERIOD, IMU queries) are answered between frames
        # too, with the last physical state (at most one poll period old).
        if now >= due['poll'] - _DUE_SLACK_S:
            emulators.imu.step(now, self._last_imu)
            emulators.sonar.step(now, self._last_sonar)
            emulators.encoders.step(now, self._last_encoders)
            due['poll'] = _next(due['poll'], now, 0.005)

    # ------------------------------------------------------------------ servo outputs
    def _on_output(self, index: int, state: OutputState) -> None:
        """Bus watcher: runs in the thread that applied the change, with the bus lock held."""
        stamp = self._event_clock_ns()
        with self._watch_lock:
            self._outputs[index] = state
            self._outputs_stamp_ns = stamp
            self.output_changes.append(ServoOutputs(stamp, tuple(self._outputs), index))
        callback = self.on_output_change
        if callback is not None:
            callback()

    def servo_outputs(self) -> ServoOutputs | None:
        """Every servo's output state now, stamped with its last change (None: no bus)."""
        with self._watch_lock:
            if not self._outputs:
                return None
            return ServoOutputs(self._outputs_stamp_ns, tuple(self._outputs), -1)

    def take_output_changes(self) -> list[ServoOutputs]:
        """The output changes since the last call, oldest first (at most 1000 kept)."""
        with self._watch_lock:
            changes = list(self.output_changes)
            self.output_changes.clear()
            return changes

    # ------------------------------------------------------------------ ground truth
    def encoder_angles_rad(self) -> np.ndarray:
        """What the 4 cable encoders measure: q_i = -dl_i / r_pulley of the true bending."""
        return np.asarray(cables.servo_angles_from_bending_vector(self.plant.u, self.rig))

    # ------------------------------------------------------------------ faults
    def device(self, name: str) -> PtyDevice:
        if self.emulators is None:
            raise ValueError('faults on ports need interface=serial')
        if name not in self.emulators.devices:
            raise ValueError(f'unknown device {name!r} (one of {", ".join(DEVICES)})')
        return self.emulators.devices[name]

    def inject(self, command: str) -> str:
        """Apply a fault command; returns what was done (ValueError for a bad command).

        See :meth:`apply_fault` for the commands."""
        event = self.apply_fault(command)
        if not event.applied:
            raise ValueError(event.detail)
        return event.detail

    def apply_fault(self, command: str) -> FaultEvent:
        """Apply a fault command and return the event (never raises for a bad command: the
        event is then refused, with the reason in ``detail``).

        Commands: ``unplug DEV``, ``replug DEV``, ``corrupt DEV PROB`` (byte corruption
        probability on outgoing bytes, 0 turns it off), ``drop DEV PROB``, ``freeze DEV on|off``,
        ``dropout DEV on|off`` (sonar, encoders), ``overload ID`` and ``overheat ID`` (servo
        alarm), ``badcrc DEV N`` (sonar, encoders: next N frames), ``noise DEV|all on|off``
        (random bytes instead of frames, see :meth:`_noise`), ``stall DEV S`` (the line dead for
        S seconds, then normal), ``camera off|on`` (/camera/obstacles stops / resumes).
        """
        with self.lock:
            try:
                detail, values = self._apply(command)
            except ValueError as error:
                return FaultEvent(
                    command, False, str(error), (('error', str(error)),), self._event_clock_ns()
                )
            return FaultEvent(command, True, detail, tuple(values), self._event_clock_ns())

    def _apply(self, command: str) -> tuple[str, list[tuple[str, str]]]:
        words = command.split()
        if not words:
            raise ValueError('empty fault command')
        verb, args = words[0], words[1:]
        if verb == 'camera' and len(args) == 1 and args[0] in ('on', 'off'):
            self.camera_enabled = args[0] == 'on'
            return f'camera {args[0]}', [('camera', args[0])]
        if verb in ('unplug', 'replug') and len(args) == 1:
            if self.emulators is None:
                raise ValueError('faults on ports need interface=serial')
            binding = self._binding(args[0])
            if args[0] == 'dynamixel':
                getattr(self.emulators.bus_server, verb)()
            elif binding is not None:
                getattr(binding, verb)()
            plugged = self.device(args[0]).is_plugged
            return f'{verb}ged {args[0]}', [
                ('device', args[0]),
                ('plugged', str(plugged).lower()),
            ]
        if verb in ('corrupt', 'drop') and len(args) == 2:
            probability = _number(args[1], 'probability')
            if not 0.0 <= probability <= 1.0:
                raise ValueError('probability must be in [0, 1]')
            faults = (
                FaultConfig(corrupt_probability=probability)
                if verb == 'corrupt'
                else FaultConfig(drop_probability=probability)
            )
            self.device(args[0]).set_faults(faults)
            return f'{verb} {args[0]} p={probability}', [
                ('device', args[0]),
                (f'{verb}_probability', repr(probability)),
            ]
        if verb in ('freeze', 'dropout') and len(args) == 2 and args[1] in ('on', 'off'):
            binding = self._binding(args[0])
            emulator = getattr(binding, 'emulator', None)
            if emulator is None or not hasattr(emulator, verb):
                raise ValueError(f'{args[0]} has no {verb} fault')
            getattr(emulator, verb)(args[1] == 'on')
            return f'{verb} {args[0]} {args[1]}', [('device', args[0]), (verb, args[1])]
        if verb == 'badcrc' and len(args) == 2:
            binding = self._binding(args[0])
            emulator = getattr(binding, 'emulator', None)
            if emulator is None or not hasattr(emulator, 'corrupt_crc'):
                raise ValueError(f'{args[0]} has no CRC to corrupt')
            count = int(_number(args[1], 'frame count'))
            emulator.corrupt_crc(count)
            return f'bad crc on {args[0]} x{count}', [('device', args[0]), ('frames', str(count))]
        if verb in ('overload', 'overheat') and len(args) == 1:
            return self._servo_alarm(verb, args[0])
        if verb == 'noise' and len(args) == 2 and args[1] in ('on', 'off'):
            return self._noise(args[0], args[1] == 'on')
        if verb == 'stall' and len(args) == 2:
            duration = _number(args[1], 'stall duration')
            if not 0.0 < duration <= MAX_STALL_S:
                raise ValueError(f'stall duration must be in (0, {MAX_STALL_S:g}] s')
            self.device(args[0]).stall(duration)
            return f'stall {args[0]} {duration:g} s', [
                ('device', args[0]),
                ('duration_s', repr(duration)),
            ]
        raise ValueError(f'unknown fault command {command!r}')

    def _servo_alarm(self, verb: str, dxl_id_text: str) -> tuple[str, list[tuple[str, str]]]:
        if self.emulators is None:
            raise ValueError('servo alarms need interface=serial')
        try:
            dxl_id = int(dxl_id_text)
        except ValueError:
            raise ValueError(f'servo id must be an integer, got {dxl_id_text!r}') from None
        kind = 'overload' if verb == 'overload' else 'overheating'
        servo = self.emulators.bus.servo_by_id(dxl_id)  # ValueError for an unknown id
        servo.inject_hardware_error(kind)
        state = servo.output_state()
        return f'{verb} on servo id {dxl_id}', [
            ('servo_id', str(dxl_id)),
            ('alarm', kind),
            ('hardware_error', str(state.hardware_error)),
            ('torque_enable', str(state.torque_enable)),
            ('output_on', str(state.output_on).lower()),
        ]

    def _noise(self, name: str, on: bool) -> tuple[str, list[tuple[str, str]]]:
        """Noise on a line instead of its frames. Sensor lines: random bytes at baud / 10 bytes
        per second (``line_baud``), paced by :class:`LineNoise`, while the emulator's own frames
        are dropped. The Dynamixel bus (half duplex, it speaks only when asked): every
        instruction is still executed but answered with random bytes of its status packet's
        length. Each line's random stream is seeded from the rig's seed and the line's name."""
        if self.emulators is None:
            raise ValueError('faults on ports need interface=serial')
        names = DEVICES if name == 'all' else (name,)
        for each in names:
            self.device(each)  # ValueError for an unknown name
        values: list[tuple[str, str]] = [('noise', 'on' if on else 'off')]
        for each in names:
            rng = random.Random(f'{self.seed}:{each}') if on else None
            if each == 'dynamixel':
                self.emulators.bus_server.set_noise(rng)
                values.append((each, 'status packets replaced' if on else 'status packets'))
            elif rng is not None:
                baud = self.line_baud[each]
                self.line_noise.start(each, self.emulators.devices[each], baud, rng)
                values.append((each, f'{baud // 10} B/s ({baud} baud)'))
            else:
                self.line_noise.stop(each)
                values.append((each, 'frames'))
        return f'noise {name} {"on" if on else "off"}', values

    def _binding(self, name: str) -> EmulatorBinding[object] | None:
        if self.emulators is None:
            raise ValueError('faults on ports need interface=serial')
        bindings = {
            'gy95t': self.emulators.imu,
            'sonar': self.emulators.sonar,
            'encoders': self.emulators.encoders,
        }
        if name == 'dynamixel':
            return None
        if name not in bindings:
            raise ValueError(f'unknown device {name!r} (one of {", ".join(DEVICES)})')
        return bindings[name]  # type: ignore[return-value]

    def close(self) -> None:
        self.line_noise.stop_all()
        if self.emulators is None:
            return
        self.emulators.bus.watch(None)
        self.emulators.bus_server.close()
        for name, device in self.emulators.devices.items():
            if name != 'dynamixel':
                device.close()


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f'{what} must be a number, got {text!r}') from None
    if not math.isfinite(value):
        raise ValueError(f'{what} must be finite, got {text!r}')
    return value


_DUE_SLACK_S = 1e-9  # rounding of summed periods, far below any device period


def _next(due_s: float, now_s: float, period_s: float) -> float:
    """The next due time on a fixed grid (skipping slots that were missed)."""
    due_s += period_s
    return due_s if due_s > now_s else now_s + period_s


def rotation_to_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix."""
    x, y, z, w = quaternion_xyzw_from_rotation(rotation)
    return np.array([w, x, y, z])


def scenario_from_params(p: Mapping[str, Any]) -> Scenario:
    """:func:`parse_scenario` of the mock's ``scenario.*`` parameters (config/mock_hardware.yaml's
    names, flattened as ``read_ros_params_yaml`` and the node's parameters give them)."""
    return parse_scenario(
        p['scenario.static_ids'],
        p['scenario.static_kinds'],
        p['scenario.static_positions_m'],
        p['scenario.static_diameters_m'],
        p['scenario.slider_ids'],
        p['scenario.slider_values'],
        p['scenario.slider_profiles'],
        p['scenario.initial_u'],
    )


def parse_scenario(
    static_ids: Sequence[str],
    static_kinds: Sequence[str],
    static_positions_m: Sequence[float],
    static_diameters_m: Sequence[float],
    slider_ids: Sequence[str],
    slider_values: Sequence[float],
    slider_profiles: Sequence[str],
    initial_u: Sequence[float],
) -> Scenario:
    """Build a scenario from flat parameter arrays (ROS parameters cannot nest lists).

    ``static_positions_m``: 3 numbers per static obstacle. ``slider_values``: 11 numbers per
    slider: origin xyz, axis xyz, s_min, s_max, speed, start (NaN = middle), start time.
    """
    n = len(static_ids)
    if not (
        len(static_kinds) == n and len(static_diameters_m) == n and len(static_positions_m) == 3 * n
    ):
        raise ValueError(
            'static obstacle arrays must have n ids, n kinds, n diameters, 3n positions'
        )
    static = tuple(
        StaticObstacle(
            static_ids[i],
            static_kinds[i],
            (
                static_positions_m[3 * i],
                static_positions_m[3 * i + 1],
                static_positions_m[3 * i + 2],
            ),
            static_diameters_m[i],
        )
        for i in range(n)
    )
    m = len(slider_ids)
    if not (len(slider_values) == 11 * m and len(slider_profiles) == m):
        raise ValueError('slider arrays must have m ids, m profiles and 11 m values')
    sliders = []
    for i in range(m):
        v = slider_values[11 * i : 11 * i + 11]
        sliders.append(
            SliderObstacle(
                slider_ids[i],
                (v[0], v[1], v[2]),
                (v[3], v[4], v[5]),
                (v[6], v[7]),
                v[8],
                slider_profiles[i],
                None if math.isnan(v[9]) else v[9],
                v[10],
            )
        )
    if len(initial_u) != 2:
        raise ValueError('initial_u must have 2 entries')
    return Scenario(static, tuple(sliders), (float(initial_u[0]), float(initial_u[1])))
