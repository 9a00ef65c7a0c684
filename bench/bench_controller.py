"""ADO-RITSMC vs the FNTSMC baseline on the mock plant, beside the paper's Table 4.

    .venv/bin/python bench/bench_controller.py            # 3 seeds, 5 s legs (~6-10 min)
    .venv/bin/python bench/bench_controller.py --quick    # 1 seed, 2.5 s legs
    .venv/bin/python bench/bench_controller.py --physics mujoco   # on the MuJoCo chain
    .venv/bin/python bench/bench_controller.py --plot vibration.png  # and the vibration figure

Set-up (ROS-free, the controller node's actuation path): 100 Hz control, measured ``u, du``
(``--state encoders``, the default: the observer's arm-state estimator on the 12-bit cable
encoders, as the graph's /arm/state; ``--state truth``: the plant's) through the 15 Hz
measurement low-pass, tip IMU specific force to the vibration
term, servos in position mode (``allocation.servo_commands``), plant at 1 kHz (``--physics
cc``: the constant-curvature plant, its flexible mode on; ``--physics mujoco``: the disk chain,
whose bending modes the cables drive) and a random generalized torque (Ornstein-Uhlenbeck,
0.005 N m, 5 Hz; the seed). The
reference is the default V path (``references.v_trajectory``) after a 0.5 s hold. Both
controllers use the same path; ADO-RITSMC with ``RitsmcGains.conservative()``, FNTSMC with its
defaults. Column "spring at u_ref": ADO-RITSMC with the servo angles computed at the reference
pose instead of the measured one (controller node ``spring_anchor: reference``), so the cable
stiffness acts as a passive spring toward the reference in addition to the control law. Per
seed, eight runs: each controller without and with the scripted disturbances, and the open loop
(servos on the contract map of the reference) without and with them.

Disturbances (``contiro_mock_hardware.disturbances``): a tip impulse of 0.02 N s along world x
(5 ms) at the vertex of the V, and a sinusoidal tip force 0.3 N along world y at 1.0 Hz during
the second leg and the final hold (from 30 % of the second leg to the end).

Metrics (defined precisely):
* peak vibration [g]: signed peak (``metrics.peak_vibration_g``, one axis) of the lateral tip
  IMU specific force (tip x or y, the axis with the larger peak) after a zero-phase 2 Hz
  second-order high-pass (removes gravity and the slow V motion), over the 1.5 s after the
  impulse; the paper's "-1.0 g".
* amplitude reduction: ``metrics.amplitude_reduction_rate(peak_FNTSMC, peak_ADO)`` per seed.
* disturbance suppression ratio: ``metrics.disturbance_suppression_ratio(D_ol, D_cl)`` with
  ``D = tip position(disturbed run) - tip position(undisturbed run)`` (same seed, 3-D) over the
  sinusoidal window, ``D_ol`` with the servos on the open-loop commands (contract map of the
  reference + the static-load winding), ``D_cl`` with the controller: 1 - rms(D_cl)/rms(D_ol).
  The same ratio on the bending vector ``u`` (the controlled coordinates) is also printed: the
  tip ratio contains the flexible deflection under the force, which the cables cannot act on.
* tracking RMSE: tip position vs the reference tip (``kinematics.tip_position(u_ref)``) over the
  V, undisturbed run (includes the flexible deflection, which the nominal model cannot see).
* chattering: ``metrics.total_variation`` of the generalized torque [N m] and of the servo
  position commands [rad] over the undisturbed run.
* step time: wall time of ``controller.step`` (observer, law, allocation) [us], p50/p99.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.signal import butter, sosfiltfilt

from contiro_bringup.pipeline import EncoderArmState
from contiro_control.allocation import TensionAllocator, position_commands, servo_commands
from contiro_control.controller import StateFilter
from contiro_control.fntsmc import FntsmcController
from contiro_control.ritsmc import AdoRitsmcController, RitsmcGains
from contiro_mock_hardware.disturbances import ImpulseEvent, SinusoidalForce
from contiro_mock_hardware.plant import Plant, PlantBase, PlantConfig
from contiro_model import metrics
from contiro_model.dynamics import NominalDynamics
from contiro_model.kinematics import tip_position
from contiro_model.references import v_trajectory
from contiro_model.rig import load_rig, read_ros_params_yaml

H = 0.01
LEAD = 0.5
RIG = load_rig()
OBSERVER_PARAMS = read_ros_params_yaml(
    Path(__file__).resolve().parents[1] / 'config' / 'observer.yaml'
)
#: set from the command line: 'cc' | 'mujoco', and the measurement 'encoders' | 'truth'
SETUP = {'physics': 'cc', 'state': 'encoders'}


@dataclass
class Record:
    t: list[float] = field(default_factory=list)
    tip: list[np.ndarray] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)
    tip_ref: list[np.ndarray] = field(default_factory=list)
    lateral: list[np.ndarray] = field(default_factory=list)
    torque: list[np.ndarray] = field(default_factory=list)
    command: list[np.ndarray] = field(default_factory=list)
    step_us: list[float] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


def make_plant(seed: int, disturbed: bool, ref, impulse_t: float, sin_window) -> PlantBase:  # type: ignore[no-untyped-def]
    cfg = PlantConfig.from_rig(
        RIG, disturbance_torque_std_nm=0.005, disturbance_torque_bandwidth_hz=5.0
    )
    plant: PlantBase
    if SETUP['physics'] == 'mujoco':
        from contiro_mock_hardware.mujoco_plant import MujocoPlant

        plant = MujocoPlant(cfg, seed=seed)
    else:
        plant = Plant(cfg, seed=seed)
    if disturbed:
        plant.add_disturbance(ImpulseEvent(impulse_t, (0.02, 0.0, 0.0), 0.005))
        plant.add_disturbance(SinusoidalForce(sin_window[0], sin_window[1], (0.0, 0.3, 0.0), 1.0))
    plant.reset(u=ref.sample(np.array(0.0))[0])
    return plant


def run(kind: str, seed: int, disturbed: bool, ref, impulse_t: float, sin_window) -> Record:  # type: ignore[no-untyped-def]
    plant = make_plant(seed, disturbed, ref, impulse_t, sin_window)
    t_end = LEAD + ref.duration_s + 1.5
    rec = Record()
    filt = StateFilter('lowpass', 15.0, 1.0 / math.sqrt(2.0), 1.0 / H)
    encoders = EncoderArmState(plant, RIG, OBSERVER_PARAMS)
    anchor_ref = kind.endswith('_ref')
    if kind.startswith('ado_ritsmc'):
        law: AdoRitsmcController | FntsmcController | None = AdoRitsmcController(
            RIG, RitsmcGains.conservative()
        )
    elif kind == 'fntsmc':
        law = FntsmcController(RIG)
    else:
        law = None
        dyn = NominalDynamics(RIG)
        alloc = TensionAllocator(RIG)
    for k in range(round(t_end / H)):
        t = k * H
        ur, dur, ddur = (np.asarray(v) for v in ref.sample(np.array(t - LEAD)))
        if law is None:  # open loop: contract map of the reference + static-load winding
            static = dyn.gravity_vector(ur) + dyn.elastic_force(ur, np.zeros(2))
            tensions = alloc.allocate(static).tensions_n
            q = position_commands(ur, RIG, tensions, installed_tension_n=RIG.cable_pretension_n)
            torque = np.zeros(2)
        else:
            measured = encoders.sample(t) if SETUP['state'] == 'encoders' else (plant.u, plant.du)
            um, dum = filt.apply(*measured)
            if k == 0:
                law.reset(um, dum)
            specific, _ = plant.imu_reading()
            started = time.perf_counter()
            out = law.step(t, um, dum, ur, dur, ddur, specific, H)
            rec.step_us.append((time.perf_counter() - started) * 1e6)
            q = servo_commands(
                'position',
                ur if anchor_ref else um,
                out.tensions_n,
                RIG,
                installed_tension_n=RIG.cable_pretension_n,
            )
            torque = out.torque_nm
        for i in range(4):
            plant.set_servo_command(i, 'position', float(q[i]))
        plant.step(H)
        state = plant.state
        rec.t.append(plant.time_s)
        rec.tip.append(state.tip_position_m)
        rec.u.append(state.u)
        rec.tip_ref.append(tip_position(ur, RIG.arm_length_m))
        rec.lateral.append(state.imu_specific_force_m_s2[:2])
        rec.torque.append(torque)
        rec.command.append(q)
    return rec


def lateral_vibration_g(rec: dict[str, np.ndarray]) -> np.ndarray:
    """The lateral tip specific force (T, 2) above 2 Hz [g]: what the vibration figures show."""
    sos = butter(2, 2.0, btype='highpass', fs=1.0 / H, output='sos')
    out: np.ndarray = sosfiltfilt(sos, rec['lateral'], axis=0) / metrics.STANDARD_GRAVITY_M_S2
    return out


def vibration_peak_g(rec: dict[str, np.ndarray], t0: float, t1: float) -> float:
    hp = lateral_vibration_g(rec) * metrics.STANDARD_GRAVITY_M_S2
    window = (rec['t'] >= t0) & (rec['t'] < t1)
    peaks = [metrics.peak_vibration_g(hp[window, axis]) for axis in (0, 1)]
    return max(peaks, key=abs)


def plot_vibration(records: dict[str, dict[str, np.ndarray]], impulse_t: float, path: Path) -> None:
    """The paper's vibration figure: each law's lateral tip acceleration around the tap."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for name, rec in records.items():
        g = lateral_vibration_g(rec)
        window = (rec['t'] >= impulse_t - 0.5) & (rec['t'] < impulse_t + 2.0)
        for axis, ax in enumerate(axes):
            ax.plot(rec['t'][window] - impulse_t, g[window, axis], lw=0.9, label=name)
    for axis, ax in enumerate(axes):
        ax.set_ylabel(f'tip {"xy"[axis]} accel. [g]')
        ax.grid(alpha=0.3)
    axes[0].legend(loc='upper right', fontsize=8)
    axes[1].set_xlabel('time after the 0.02 N s tap [s]')
    axes[0].set_title(f'lateral tip vibration, V path vertex ({SETUP["physics"]} plant, seed 0)')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='1 seed, 2.5 s legs')
    parser.add_argument('--seeds', type=int, default=None)
    parser.add_argument('--physics', choices=('cc', 'mujoco'), default='cc')
    parser.add_argument('--state', choices=('encoders', 'truth'), default='encoders')
    parser.add_argument('--plot', type=Path, default=None, help='vibration figure (PNG), seed 0')
    args = parser.parse_args(argv)
    SETUP.update(physics=args.physics, state=args.state)
    leg = 2.5 if args.quick else 5.0
    seeds = list(range(args.seeds if args.seeds else (1 if args.quick else 3)))
    ref = v_trajectory(rig=RIG, leg_duration_s=leg)
    vertex_t = LEAD + leg
    impulse_t = vertex_t
    sin_window = (vertex_t + 0.3 * leg, LEAD + ref.duration_s + 1.5)
    v_window = (LEAD, LEAD + ref.duration_s)
    laws = ('ado_ritsmc', 'ado_ritsmc_ref', 'fntsmc')
    rows: dict[str, dict[str, list[float]]] = {k: {} for k in laws}
    started = time.perf_counter()
    for seed in seeds:
        open_d = run('open', seed, True, ref, impulse_t, sin_window).arrays()
        open_c = run('open', seed, False, ref, impulse_t, sin_window).arrays()
        d_ol = open_d['tip'] - open_c['tip']
        du_ol = open_d['u'] - open_c['u']
        peaks = {}
        disturbed: dict[str, dict[str, np.ndarray]] = {}
        for kind in laws:
            clean = run(kind, seed, False, ref, impulse_t, sin_window).arrays()
            dist = run(kind, seed, True, ref, impulse_t, sin_window).arrays()
            disturbed[kind] = dist
            r = rows[kind]
            tw = (clean['t'] >= v_window[0]) & (clean['t'] <= v_window[1])
            rmse_mm = 1e3 * metrics.rmse(clean['tip'][tw] - clean['tip_ref'][tw])
            sw = (dist['t'] >= sin_window[0]) & (dist['t'] < sin_window[1])
            d_cl = dist['tip'] - clean['tip']
            dsr = metrics.disturbance_suppression_ratio(d_ol[sw], d_cl[sw])
            dsr_u = metrics.disturbance_suppression_ratio(du_ol[sw], dist['u'][sw] - clean['u'][sw])
            peak = vibration_peak_g(dist, impulse_t, impulse_t + 1.5)
            peaks[kind] = peak
            steps = np.asarray(clean['step_us'])
            for key, value in (
                ('peak_g', peak),
                ('peak_abs', abs(peak)),
                ('dsr', dsr),
                ('dsr_u', dsr_u),
                ('rmse_mm', rmse_mm),
                ('tv_torque', metrics.total_variation(clean['torque'])),
                ('tv_command', metrics.total_variation(clean['command'])),
                ('step_p50', float(np.percentile(steps, 50))),
                ('step_p99', float(np.percentile(steps, 99))),
            ):
                r.setdefault(key, []).append(value)
            print(
                f'  seed {seed} {kind:10s} peak {peak:+.3f} g  DSR {100 * dsr:6.1f} %  '
                f'RMSE {rmse_mm:6.2f} mm  TV(tau) {r["tv_torque"][-1]:7.2f} N m',
                flush=True,
            )
        if args.plot is not None and seed == seeds[0]:
            plotted = {'servos held open loop': open_d}
            plotted.update({kind: disturbed[kind] for kind in ('ado_ritsmc', 'fntsmc')})
            plot_vibration(plotted, impulse_t, args.plot)
            print(f'  vibration figure: {args.plot}', flush=True)
        ol_peak = vibration_peak_g(open_d, impulse_t, impulse_t + 1.5)
        for kind in ('ado_ritsmc', 'ado_ritsmc_ref'):
            rows[kind].setdefault('reduction', []).append(
                metrics.amplitude_reduction_rate(peaks['fntsmc'], peaks[kind])
            )
        rows['fntsmc'].setdefault('reduction', []).append(0.0)
        print(f'  seed {seed} open loop  peak {ol_peak:+.3f} g', flush=True)

    def fmt(kind: str, key: str, scale: float = 1.0, digits: int = 2) -> str:
        v = np.asarray(rows[kind][key]) * scale
        if len(v) == 1:
            return f'{v[0]:.{digits}f}'
        return f'{np.mean(v):.{digits}f} ± {np.std(v):.{digits}f}'

    print()
    print(
        f'ADO-RITSMC vs FNTSMC on the mock plant ({args.physics}, state from {args.state}; '
        f'V path, {leg:g} s legs, seeds {seeds}, mean ± std over seeds)'
    )
    print(
        '| metric | paper ADO-RITSMC | paper FNTSMC | ADO-RITSMC | ADO-RITSMC (spring at '
        'u_ref) | FNTSMC |'
    )
    print('|---|---|---|---|---|---|')
    table = (
        (
            'peak vibration acceleration, magnitude [g]',
            '1.0 (-1.0)',
            '1.2 (-1.2)',
            'peak_abs',
            1,
            3,
        ),
        ('amplitude reduction vs FNTSMC [%]', '16.7', '-', 'reduction', 100.0, 1),
        ('disturbance suppression ratio, tip [%]', '> 90', '< 75', 'dsr', 100.0, 1),
        ('disturbance suppression ratio, u [%]', '', '', 'dsr_u', 100.0, 1),
        ('tip tracking RMSE [mm]', '-', '-', 'rmse_mm', 1.0, 2),
        ('TV of generalized torque [N m]', '-', '-', 'tv_torque', 1.0, 2),
        ('TV of servo commands [rad]', '-', '-', 'tv_command', 1.0, 2),
        ('control step p50 [us]', '<= 10 ms', '', 'step_p50', 1.0, 0),
        ('control step p99 [us]', '<= 10 ms', '', 'step_p99', 1.0, 0),
    )
    for label, paper_a, paper_f, key, scale, digits in table:
        fnt = '-' if key == 'reduction' else fmt('fntsmc', key, scale, digits)
        ado = fmt('ado_ritsmc', key, scale, digits)
        ado_ref = fmt('ado_ritsmc_ref', key, scale, digits)
        print(f'| {label} | {paper_a} | {paper_f} | {ado} | {ado_ref} | {fnt} |')
    print(f'\n(wall time {time.perf_counter() - started:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
