"""One planning pipeline in closed loop, ROS-free, on the plant's clock, with the planner's
compute time charged: the harness of the paper's Tables 1-2 (issue 15).

What the graph does, without processes or DDS, so a run is repeatable for a given seed:

* **planner** (STO-MPC, GO-MPC or APF-MPC, as the replanner node builds them from
  config/replanner.yaml) ticks at ``replan_rate_hz``. An idle planner plans from the state at
  the tick (``receding.plan_start``: the previous plan while the arm is within
  ``anchor_tolerance_rad`` of it, else the measurement) against the obstacles' truth at the
  tick. **The plan reaches the controller only ``solve_s`` after the tick**, cut to that time
  (``receding.shift_plan``), as the node's worker thread publishes it when done. ``solve_s``
  is the solve's measured wall time (``charge='measured'``) or, machine-independent, the
  solve's iteration count times a fixed cost per iteration of that planner
  (``charge='iterations'``: an IPOPT solve that needs 300 iterations is charged for them).
  STO-MPC's iteration count is fixed by its configuration, so its charge is constant. Ticks
  while a solve is outstanding are overruns: the controller keeps the previous plan (the node
  republishes it, which changes nothing).
* **arm state**: the observer's ``ArmStateEstimator`` (config/observer.yaml's ``arm.*``) on the
  cable encoders' 12-bit angles at the control rate, as the graph's observer publishes
  /arm/state; planner and controller both take its estimate.
* **controller** (ADO-RITSMC or FNTSMC) at ``control_rate_hz`` on that estimate through the
  node's measurement low-pass, the plan as a ``SampledReference``, servo position commands
  through ``allocation.servo_commands`` (the controller node's position actuation path).
* **plant**: the mock's constant-curvature plant or its MuJoCo chain, with the scene of
  config/mock_hardware.yaml (the post and the slider), stepped at its 1 ms step.

The obstacles reach the planner through the observer's obstacle estimator
(``obstacle_estimator.make_estimator`` with config/observer.yaml's kind and tuning, one per
obstacle), fed the mock camera's measurements: truth plus Gaussian noise of ``camera_noise_m``
at ``camera_rate_hz`` (config/mock_hardware.yaml), drawn from the run's seed. Every pipeline
gets the same measurements for a seed, so what differs comes from the planner (its plans and
its compute time). As in the observer node, a slider's measurements are projected onto its rail
(``obstacles.rail_values``). Left out against the graph: the sonar. The seed also seeds
STO-MPC's sampling.

Figures (:class:`PipelineResult`): tip against the plan the controller had (the controller's
reference tip) and against the task path, each as RMSE / MAE / MaxAE [m] of the 3-D error
norm (the paper's Table 2); the arm's least clearance to any obstacle [m] and the steps in
contact; the solve times [s] (the paper's Table 1 "peak computation time"), overruns and plans
that were not feasible.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from contiro_control.allocation import servo_commands
from contiro_control.controller import SampledReference, StateFilter
from contiro_control.fntsmc import FntsmcController
from contiro_control.ritsmc import AdoRitsmcController, RitsmcGains
from contiro_mock_hardware.mock_rig import MockRig, scenario_from_params
from contiro_mock_hardware.plant import PlantBase
from contiro_model import cables, kinematics
from contiro_model.references import blend_from
from contiro_model.rig import RigParameters, load_rig, read_ros_params_yaml
from contiro_perception.arm_state import ArmStateEstimator, arm_tuning
from contiro_perception.obstacle_estimator import estimator_tuning, make_estimator
from contiro_perception.obstacle_measurement import (
    RailLine,
    project_covariance_onto_line,
    project_onto_line,
)
from contiro_planner.planner import (
    ObstaclePrediction,
    Plan,
    Planner,
    make_planner,
    planner_parameters,
)
from contiro_planner.problem import TabulatedReference
from contiro_planner.receding import cylinder_as_spheres, plan_start, shift_plan
from contiro_planner.tasks import ShiftedReference, task_reference

FloatArray = NDArray[np.float64]

__all__ = [
    'CHARGES',
    'CONTROLLERS',
    'ITERATION_COST_S',
    'PHYSICS',
    'PIPELINES',
    'EncoderArmState',
    'PipelineConfig',
    'PipelineResult',
    'run_pipeline',
]

CHARGES = ('measured', 'iterations')
#: The planning pipelines: name -> (planner kind, planner parameters on top of
#: config/replanner.yaml's). ``*_rti``: the NLP baselines on CasADi's SQP real-time iteration
#: (one qpOASES QP per cycle, ``go_mpc.GoMpcConfig.solver``) instead of IPOPT, as they would be
#: run in real time.
PIPELINES: Mapping[str, tuple[str, Mapping[str, Any]]] = {
    'sto_mpc': ('sto_mpc', {}),
    'go_mpc': ('go_mpc', {}),
    'apf_mpc': ('apf_mpc', {}),
    'go_mpc_rti': ('go_mpc', {'solver': 'sqp_rti'}),
    'apf_mpc_rti': ('apf_mpc', {'solver': 'sqp_rti'}),
}
CONTROLLERS = ('ado_ritsmc', 'fntsmc')
PHYSICS = ('cc', 'mujoco')
#: Wall time per solver iteration charged in ``charge='iterations'`` [s]: the median of
#: solve time / iterations measured by this harness (``charge='measured'``, O path, 24 s, CC
#: plant, seed 0) on the development machine: STO-MPC 0.98-1.54 ms per plan (one sampling
#: iteration), GO-MPC 10.6-13.1 ms and APF-MPC 10.0-10.5 ms per IPOPT iteration, two runs;
#: on the SQP real-time iteration 7.2-7.4 ms (GO-MPC) and 6.2 ms (APF-MPC) per QP.
#: Machine-independent, so such a run repeats to the digit for a seed.
ITERATION_COST_S: Mapping[str, float] = {
    'sto_mpc': 1.3e-3,
    'go_mpc': 11.0e-3,
    'apf_mpc': 10.0e-3,
    'go_mpc_rti': 7.3e-3,
    'apf_mpc_rti': 6.2e-3,
}


@dataclass(frozen=True)
class PipelineConfig:
    """One run. Times [s], rates [Hz]; ``planner`` a name of PIPELINES, ``controller`` in
    CONTROLLERS, ``physics`` in PHYSICS, ``charge`` in CHARGES, ``task`` 'o' or 'v'."""

    planner: str = 'sto_mpc'
    controller: str = 'ado_ritsmc'
    physics: str = 'cc'
    task: str = 'o'
    seed: int = 0
    duration_s: float = 24.0
    charge: str = 'measured'
    iteration_cost_s: Mapping[str, float] = field(default_factory=lambda: dict(ITERATION_COST_S))
    control_rate_hz: float = 100.0
    start_s: float = 0.5  # the task (blended from the start pose) begins here
    #: Obstacle estimator kind (None: config/observer.yaml's ``estimator``).
    estimator: str | None = None
    #: Planner parameters on top of config/replanner.yaml's (``make_planner`` keywords).
    planner_overrides: Mapping[str, Any] = field(default_factory=dict)
    config_dir: Path | None = None  # default: the repository's config/

    def __post_init__(self) -> None:
        for name, value, allowed in (
            ('planner', self.planner, tuple(PIPELINES)),
            ('controller', self.controller, CONTROLLERS),
            ('physics', self.physics, PHYSICS),
            ('charge', self.charge, CHARGES),
            ('task', self.task, ('o', 'v')),
        ):
            if value not in allowed:
                raise ValueError(f'{name} must be one of {allowed}, got {value!r}')
        for name, number in (
            ('duration_s', self.duration_s),
            ('control_rate_hz', self.control_rate_hz),
        ):
            if not math.isfinite(number) or number <= 0.0:
                raise ValueError(f'{name} must be finite and > 0, got {number!r}')
        if not math.isfinite(self.start_s) or self.start_s < 0.0:
            raise ValueError(f'start_s must be finite and >= 0, got {self.start_s!r}')
        if self.charge == 'iterations':
            cost = self.iteration_cost_s.get(self.planner)
            if cost is None or not math.isfinite(cost) or cost < 0.0:
                raise ValueError(
                    f'iteration_cost_s[{self.planner!r}] must be finite and >= 0, got {cost!r}'
                )


@dataclass(frozen=True)
class PipelineResult:
    """Figures of one run (see the module docstring); series for the plots."""

    config: PipelineConfig
    plan_rmse_m: float
    plan_mae_m: float
    plan_max_m: float
    task_rmse_m: float
    task_mae_m: float
    task_max_m: float
    min_clearance_m: float
    contact_steps: int
    solve_s: FloatArray  # every solve's measured wall time
    charged_s: FloatArray  # what each plan was delayed by
    iterations: NDArray[np.int64]  # every solve's iteration count
    plans: int
    overruns: int
    infeasible_plans: int
    #: solves the planner refused (ValueError, e.g. a state past the bending limit), with times
    plan_errors: tuple[str, ...]
    time_s: FloatArray  # control instants
    tip_m: FloatArray  # (T, 3) true tip
    plan_tip_m: FloatArray  # (T, 3) the controller's reference tip
    task_tip_m: FloatArray  # (T, 3) the task path's tip
    #: (T,) |estimated - true velocity| [m/s] of the dynamic obstacle(s) (the largest)
    obstacle_velocity_error_m_s: FloatArray

    def velocity_figures(
        self, window_s: float = 0.5, band_m_s: float = 0.01
    ) -> tuple[float, float, float]:
        """The obstacle-velocity estimate's RMSE [m/s] over the run, its convergence time [s]:
        the end of the first ``window_s`` window whose RMS error is within ``band_m_s`` (a
        windowed RMS, so single noise excursions do not set it; nan if never), and its
        steady-state error [m/s]: the median of the error after that."""
        e = self.obstacle_velocity_error_m_s
        if e.size == 0:
            return math.nan, math.nan, math.nan
        rmse = float(np.sqrt(np.mean(e * e)))
        n = max(1, round(window_s / float(np.median(np.diff(self.time_s)))))
        windowed = np.sqrt(np.convolve(e * e, np.ones(n) / n, mode='valid'))
        inside = np.flatnonzero(windowed <= band_m_s)
        if inside.size == 0:
            return rmse, math.nan, math.nan
        end = int(inside[0]) + n - 1
        return rmse, float(self.time_s[end]), float(np.median(e[end:]))

    def figures(self) -> dict[str, float]:
        """The scalar figures, named with their units."""
        solve = self.charged_s if self.charged_s.size else np.array([math.nan])
        return {
            'plan_rmse_mm': 1e3 * self.plan_rmse_m,
            'plan_mae_mm': 1e3 * self.plan_mae_m,
            'plan_max_mm': 1e3 * self.plan_max_m,
            'task_rmse_mm': 1e3 * self.task_rmse_m,
            'task_mae_mm': 1e3 * self.task_mae_m,
            'task_max_mm': 1e3 * self.task_max_m,
            'min_clearance_mm': 1e3 * self.min_clearance_m,
            'contact_steps': float(self.contact_steps),
            # the charged solve times (= the measured ones with charge='measured')
            'solve_p50_ms': 1e3 * float(np.percentile(solve, 50)),
            'solve_p99_ms': 1e3 * float(np.percentile(solve, 99)),
            'solve_max_ms': 1e3 * float(np.max(solve)),
            'plans': float(self.plans),
            'overruns': float(self.overruns),
            'infeasible_plans': float(self.infeasible_plans),
            'plan_errors': float(len(self.plan_errors)),
            **dict(
                zip(
                    ('velocity_rmse_m_s', 'velocity_convergence_s', 'velocity_steady_m_s'),
                    self.velocity_figures(),
                    strict=True,
                )
            ),
        }


def _config_path(config: PipelineConfig, name: str) -> Path:
    base = config.config_dir or Path(__file__).resolve().parents[3] / 'config'
    return base / name


def _planner_from_yaml(
    config: PipelineConfig, rig: RigParameters
) -> tuple[Planner, dict[str, Any]]:
    """The planner as the replanner node builds it from config/replanner.yaml (+ overrides),
    and the flattened file."""
    p = read_ros_params_yaml(_config_path(config, 'replanner.yaml'))
    kind, pipeline_params = PIPELINES[config.planner]
    params = planner_parameters(kind, {**p, 'seed': config.seed})
    params.update(pipeline_params)
    params.update(config.planner_overrides)
    return make_planner(kind, rig, **params), p


def _mock_rig(config: PipelineConfig, rig: RigParameters) -> MockRig:
    p = read_ros_params_yaml(_config_path(config, 'mock_hardware.yaml'))
    scenario = scenario_from_params(p)
    return MockRig(rig, scenario, serial=False, physics=config.physics, seed=config.seed)


class EncoderArmState:
    """The observer's ``ArmStateEstimator`` on a plant's cable encoders (what the mock's encoder
    board reports: the cable map of the true bending), quantised to the rig's encoder
    resolution; ROS-free, as the graph's /arm/state."""

    def __init__(self, plant: PlantBase, rig: RigParameters, observer_params: Mapping[str, Any]):
        self._plant = plant
        self._rig = rig
        self._estimator = ArmStateEstimator(rig, **arm_tuning(observer_params))
        self._step_rad = 2.0 * math.pi / 2**rig.encoder_bits
        self.last_angles_rad = np.zeros(4)  # the last encoder reading (quantised) [rad]

    def sample(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Read the encoders at ``t_s`` [s]: the estimate ``(u, du)`` [rad, rad/s] (copies)."""
        angles = np.asarray(cables.servo_angles_from_bending_vector(self._plant.u, self._rig))
        quantised = np.round(angles / self._step_rad) * self._step_rad
        self.last_angles_rad = quantised
        self._estimator.update_encoder_angles(t_s, quantised)
        self._estimator.predict(t_s)
        u, du = self._estimator.state
        return u.copy(), du.copy()


class _CameraObserver:
    """The observer's obstacle estimators fed with mock camera frames (ROS-free): one
    estimator per obstacle, static ones with the static tuning."""

    def __init__(
        self,
        plant: PlantBase,
        kind: str,
        observer_params: Mapping[str, Any],
        camera_rate_hz: float,
        camera_noise_m: float,
        rng: np.random.Generator,
    ) -> None:
        self._plant = plant
        self._period_s = 1.0 / camera_rate_hz
        self._noise_m = camera_noise_m
        self._variance = np.full(3, camera_noise_m**2)
        self._rng = rng
        self._next_s = 0.0
        # the sliders' rails, in the order of the dynamic obstacles (observer.yaml)
        dynamic_ids = [
            i
            for i, moving in zip(
                observer_params['obstacles.ids'], observer_params['obstacles.dynamic'], strict=True
            )
            if moving
        ]
        values = [float(v) for v in observer_params['obstacles.rail_values']]
        floor = float(observer_params['obstacles.rail_floor_variance_m2'])
        self._rails: dict[str, tuple[FloatArray, FloatArray, FloatArray]] = {}
        for k, obstacle_id in enumerate(dynamic_ids):
            rail = RailLine(
                tuple(values[6 * k : 6 * k + 3]),  # type: ignore[arg-type]
                tuple(values[6 * k + 3 : 6 * k + 6]),  # type: ignore[arg-type]
                floor,
            )
            variance = np.diag(
                project_covariance_onto_line(np.eye(3) * camera_noise_m**2, rail.direction, floor)
            )
            self._rails[obstacle_id] = (
                np.asarray(rail.point_m),
                np.asarray(rail.direction),
                variance,
            )
        self.estimators = {
            snap.obstacle_id: make_estimator(
                kind,  # type: ignore[arg-type]
                **estimator_tuning(kind, observer_params, static=not snap.dynamic),  # type: ignore[arg-type]
            )
            for snap in plant.obstacle_field.snapshots(0.0)
        }

    def observe(self, t_s: float) -> None:
        """Camera frames due up to ``t_s`` [s] (their own grid), into the estimators."""
        while self._next_s <= t_s + 1e-12:
            for snap in self._plant.obstacle_field.snapshots(self._next_s):
                position = np.array(snap.position_m, dtype=np.float64)
                if snap.kind == 'cylinder':
                    position[2] = snap.z_min_m  # the post at its axis foot, as the node has it
                position += self._rng.normal(0.0, self._noise_m, 3)
                variance = self._variance
                rail = self._rails.get(snap.obstacle_id)
                if rail is not None:
                    position = project_onto_line(position, rail[0], rail[1])
                    variance = rail[2]
                self.estimators[snap.obstacle_id].update(self._next_s, position, variance)
            self._next_s += self._period_s

    def velocity_error_m_s(self, t_s: float) -> float:
        """The largest |estimated - true velocity| [m/s] over the dynamic obstacles at ``t_s``
        (0 without one)."""
        worst = 0.0
        for snap in self._plant.obstacle_field.snapshots(t_s):
            if snap.dynamic:
                estimator = self.estimators[snap.obstacle_id]
                estimator.predict(t_s)
                error = estimator.state.velocity_m_s - snap.velocity_m_s
                worst = max(worst, float(np.linalg.norm(error)))
        return worst

    def predictions(
        self, t_s: float, tip_z_m: float, cylinder_height_m: float
    ) -> list[ObstaclePrediction]:
        """The estimates at ``t_s`` as the planner's spheres (posts as two spheres, as the
        replanner node does)."""
        out: list[ObstaclePrediction] = []
        for snap in self._plant.obstacle_field.snapshots(t_s):
            estimator = self.estimators[snap.obstacle_id]
            estimator.predict(t_s)
            position, velocity, position_cov, velocity_cov = estimator.state
            estimate = ObstaclePrediction(
                position,
                velocity,
                snap.radius_m,
                stamp_s=t_s,
                position_cov_m2=position_cov,
                velocity_cov_m2_s2=velocity_cov,
                obstacle_id=snap.obstacle_id,
            )
            if snap.kind == 'cylinder':
                out.extend(cylinder_as_spheres(estimate, tip_z_m, cylinder_height_m))
            else:
                out.append(estimate)
        return out


def _errors(a: FloatArray, b: FloatArray) -> tuple[float, float, float]:
    """RMSE, MAE and MaxAE [m] of the 3-D distance between rows of ``a`` and ``b``."""
    e = np.linalg.norm(a - b, axis=1)
    return float(np.sqrt(np.mean(e * e))), float(np.mean(e)), float(np.max(e))


def _reference_from(shifted: tuple[FloatArray, FloatArray, FloatArray, FloatArray]) -> Any:
    times, u, du, ddu = shifted
    return SampledReference(times, u, du, ddu)


def run_pipeline(config: PipelineConfig, rig: RigParameters | None = None) -> PipelineResult:
    """Run ``config`` (see the module docstring) and return its figures."""
    rig = rig or load_rig()
    mock = _mock_rig(config, rig)
    plant = mock.plant
    planner, replanner_params = _planner_from_yaml(config, rig)
    if hasattr(planner, 'warm_up'):
        planner.warm_up()
    plan_period_s = 1.0 / float(replanner_params['replan_rate_hz'])
    anchor_tolerance = float(replanner_params['anchor_tolerance_rad'])
    cylinder_height = float(replanner_params['obstacles.cylinder_height_m'])
    observer_params = read_ros_params_yaml(_config_path(config, 'observer.yaml'))
    mock_params = read_ros_params_yaml(_config_path(config, 'mock_hardware.yaml'))
    observer = _CameraObserver(
        plant,
        config.estimator or str(observer_params['estimator']),
        observer_params,
        float(mock_params['camera_rate_hz']),
        float(mock_params['camera_noise_m']),
        np.random.default_rng(config.seed),
    )

    dt_control = 1.0 / config.control_rate_hz
    plant_dt = plant.config.dt_s
    plant_steps = max(1, round(dt_control / plant_dt))
    law: AdoRitsmcController | FntsmcController = (
        AdoRitsmcController(rig, RitsmcGains.conservative())
        if config.controller == 'ado_ritsmc'
        else FntsmcController(rig)
    )
    state_filter = StateFilter('lowpass', 15.0, 1.0 / math.sqrt(2.0), config.control_rate_hz)

    arm_state = EncoderArmState(plant, rig, observer_params)
    u0 = plant.u.copy()
    task = task_reference({'task.kind': config.task}, rig)
    blended = blend_from(u0, task, float(replanner_params['blend_s']), rig)
    task_path = ShiftedReference(
        TabulatedReference(blended, 0.0, blended.duration_s, 0.01), config.start_s
    )
    hold = SampledReference([0.0], u0[None, :])
    reference: Any = hold

    last_plan: Plan | None = None
    # (time it takes effect, plan; None: the planner refused the state and publishes nothing)
    pending: tuple[float, Plan | None] | None = None
    next_tick_s = config.start_s
    solves: list[float] = []
    charged: list[float] = []
    iterations: list[int] = []
    overruns = 0
    infeasible = 0
    plan_errors: list[str] = []

    times: list[float] = []
    tips: list[FloatArray] = []
    plan_tips: list[FloatArray] = []
    task_tips: list[FloatArray] = []
    min_clearance = math.inf
    velocity_errors: list[float] = []
    contact_steps = 0

    steps = round(config.duration_s / dt_control)
    for k in range(steps):
        t = k * dt_control
        observer.observe(t)
        u_now, du_now = arm_state.sample(t)
        if pending is not None and t >= pending[0]:
            done = pending[1]
            if done is not None:
                shifted = shift_plan(done, t)
                if shifted is not None:
                    reference = _reference_from(shifted)
                last_plan = done
            pending = None
        if t >= next_tick_s - 1e-9:
            tick = next_tick_s
            next_tick_s += plan_period_s
            if pending is not None:
                overruns += 1
            else:
                start_u, start_du, _ = plan_start(last_plan, t, u_now, du_now, anchor_tolerance)
                tip_z = float(kinematics.tip_position(start_u, rig.arm_length_m)[2])
                obstacles = observer.predictions(t, tip_z, cylinder_height)
                began = time.perf_counter()
                plan: Plan | None
                try:
                    plan = planner.plan(t, start_u, start_du, task_path, obstacles)
                except ValueError as error:
                    # the node logs it, publishes nothing and the controller keeps its plan
                    # (replanner_node._solve): e.g. the arm pushed past the bending limit
                    plan = None
                    plan_errors.append(f't = {t:.2f} s: {error}')
                solve = time.perf_counter() - began
                solves.append(solve)
                count = plan.stats.iterations if plan is not None else 0
                iterations.append(count)
                delay = (
                    solve
                    if config.charge == 'measured'
                    else config.iteration_cost_s[config.planner] * max(1, count)
                )
                charged.append(delay)
                infeasible += int(plan is not None and not plan.feasible)
                # a late solve is published late: it takes effect at the control cycle after
                pending = (tick + delay, plan)
        u_meas, du_meas = state_filter.apply(u_now, du_now)
        ur, dur, ddur = reference.sample(t)
        if k == 0:
            law.reset(u_meas, du_meas)
        specific, _ = plant.imu_reading()
        out = law.step(t, u_meas, du_meas, ur, dur, ddur, specific, dt_control)
        q = servo_commands(
            'position', u_meas, out.tensions_n, rig, installed_tension_n=rig.cable_pretension_n
        )
        for i in range(4):
            plant.set_servo_command(i, 'position', float(q[i]))
        plant.steps(plant_steps)
        tip, _ = plant.tip_pose()
        times.append(plant.time_s)
        tips.append(tip.copy())
        plan_tips.append(kinematics.tip_position(ur, rig.arm_length_m))
        task_tips.append(
            kinematics.tip_position(task_path.sample(np.array(plant.time_s))[0], rig.arm_length_m)
        )
        clearances = plant.clearances()
        if clearances:
            least = min(clearances.values())
            min_clearance = min(min_clearance, least)
            contact_steps += int(least < 0.0)
        velocity_errors.append(observer.velocity_error_m_s(plant.time_s))

    time_s = np.asarray(times)
    tip_m = np.asarray(tips)
    plan_tip_m = np.asarray(plan_tips)
    task_tip_m = np.asarray(task_tips)
    scored = time_s >= config.start_s
    plan_err = _errors(tip_m[scored], plan_tip_m[scored])
    task_err = _errors(tip_m[scored], task_tip_m[scored])
    mock.close()
    return PipelineResult(
        config,
        *plan_err,
        *task_err,
        min_clearance,
        contact_steps,
        np.asarray(solves),
        np.asarray(charged),
        np.asarray(iterations, dtype=np.int64),
        len(solves),
        overruns,
        infeasible,
        tuple(plan_errors),
        time_s,
        tip_m,
        plan_tip_m,
        task_tip_m,
        np.asarray(velocity_errors),
    )
