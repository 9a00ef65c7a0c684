"""The sim graph split over two computers (issue 19): config/graphs/sim_split.yaml on two network
namespaces joined by a veth pair, which DDS treats as two hosts.

``rig`` runs the mock, the drivers, the bridge, the observer and the controller;
``workstation`` runs the replanner. Each half is started as a user starts it on its computer
(``contiro up sim_split --host NAME --peer OTHER_IP``), with the same ROS_DOMAIN_ID, discovery
on loopback plus the named peer (ROS_STATIC_PEERS): nothing is sent outside the namespaces, and
the test's own process (outside both) must not see the graph at all. Checked, in one run:

1. Normal running, recorded on the rig for RUN_S: the one-host test's rates and issue 12's
   closed-loop bounds (test_graph.py), with the references crossing the link.
2. The link set down for LINK_DOWN_S, then up: from the last plan the rig received, the
   controller follows it up to ``reference_timeout_s``, holds, stops commanding after
   ``input_loss_stop_s`` and says so on /diagnostics; the bridge turns the torque off; no
   contact, the arm inside its stop; commands, torque and tracking come back after the link.
3. The workstation half stopped and started again: the same, with a fresh replanner.
4. Both halves stop cleanly (exit 0, nothing left behind).
1 runs with the slider moving, as test_graph.py; 2 and 3 with it parked, as the safety suite.

Needs root and iproute2 (``ip netns``), which CI has. Where they are missing the test fails and
says why (the suite never skips at run time); deselect it there with ``-k "not two_host"``.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from contiro_bringup.closed_loop import acceptance_bounds
from contiro_ros_common.process import NodeProcess

RUN_S = 22.0
LINK_DOWN_S = 3.0
# The rig half's settings this test relies on (config/controller.yaml, dynamixel_bridge.yaml).
REFERENCE_TIMEOUT_S = 0.5
INPUT_LOSS_STOP_S = 0.5
COMMAND_TIMEOUT_S = 0.1
KEEP_LAST_GOAL_S = 0.4
# A loaded 2-core machine's scheduling on top of a timeout, and a VM stall (50-100 ms).
SCHEDULING_S = 0.15
# Link back -> commands again: the replanner's next plan, which needs a fresh /arm/state from
# across the link (reliable writers resend at once; discovery is not lost in 3 s).
RESUME_BOUND_S = 3.0
# A fresh workstation half: process start, imports, discovery over the link, first plan.
RESTART_BOUND_S = 60.0
# After a resumption the arm rejoins the task (a blend of replanner blend_s from where it is):
# its bending error against the plan in the window RECOVERED_WINDOW_S after commands resume.
RECOVERED_WINDOW_S = (4.0, 7.0)
RECOVERED_BENDING_M = 0.010
# The one-host test's bounds (test_graph.py).
_BOUNDS = acceptance_bounds()
MAX_PEAK_VIBRATION_G = 3.0


def _netns_unavailable() -> str:
    if shutil.which('ip') is None:
        return 'iproute2 (the ip command) is not installed'
    if os.geteuid() != 0:
        return 'network namespaces need root'
    return ''


@dataclass
class TwoHosts:
    """Two network namespaces joined by a veth pair (/30 private subnet), each with its loopback
    up. Names carry the test process's pid so that parallel sessions do not collide."""

    tag: int

    def __post_init__(self) -> None:
        self.rig = f'contiro_rig_{self.tag}'
        self.workstation = f'contiro_ws_{self.tag}'
        self.rig_link = f'ctr{self.tag}r'[:15]
        self.workstation_link = f'ctr{self.tag}w'[:15]
        subnet = f'10.231.{self.tag % 250}'
        self.rig_ip, self.workstation_ip = f'{subnet}.1', f'{subnet}.2'

    def create(self) -> None:
        self.delete()  # left over by a killed session with the same pid
        for namespace in (self.rig, self.workstation):
            _ip('netns', 'add', namespace)
            _ip('-n', namespace, 'link', 'set', 'lo', 'up')
        _ip('link', 'add', self.rig_link, 'type', 'veth', 'peer', 'name', self.workstation_link)
        for namespace, link, address in (
            (self.rig, self.rig_link, self.rig_ip),
            (self.workstation, self.workstation_link, self.workstation_ip),
        ):
            _ip('link', 'set', link, 'netns', namespace)
            _ip('-n', namespace, 'addr', 'add', f'{address}/30', 'dev', link)
            _ip('-n', namespace, 'link', 'set', link, 'up')

    def set_link(self, up: bool) -> None:
        """The rig's end of the link up or down (as a cable pulled at the rig)."""
        _ip('-n', self.rig, 'link', 'set', self.rig_link, 'up' if up else 'down')

    def delete(self) -> None:
        for namespace in (self.rig, self.workstation):
            subprocess.run(['ip', 'netns', 'del', namespace], capture_output=True, check=False)

    def command(self, namespace: str, *argv: str) -> list[str]:
        return ['ip', 'netns', 'exec', namespace, *argv]


def _ip(*argv: str) -> None:
    result = subprocess.run(['ip', *argv], capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f'ip {" ".join(argv)}: {result.stderr.strip()}')


@pytest.fixture(scope='module')
def hosts() -> Iterator[TwoHosts]:
    missing = _netns_unavailable()
    if missing:  # fails, never skips (test/safety/test_stream_stalls.py forbids run-time skips)
        pytest.fail(
            f'the two-host test cannot run here: {missing}. It builds two network namespaces '
            '(ip netns, a veth pair): run it as root with iproute2 installed, or deselect it '
            '(-k "not two_host").'
        )
    pair = TwoHosts(os.getpid() % 100000)
    pair.create()
    try:
        yield pair
    finally:
        pair.delete()


def _contiro(*argv: str) -> list[str]:
    return [sys.executable, '-m', 'contiro_bringup.cli', *argv]


def _wait_for_line(process: NodeProcess, text: str, timeout_s: float) -> float:
    started = time.monotonic()
    while time.monotonic() - started < timeout_s:
        if text in process.output():
            return time.monotonic() - started
        if not process.is_running():
            raise AssertionError(
                f'{process.name} exited ({process.returncode}):\n{process.output()}'
            )
        time.sleep(0.2)
    raise AssertionError(f'{process.name}: no {text!r} in {timeout_s:.0f} s:\n{process.output()}')


def _stamp_s(message: object) -> float:
    stamp = message.header.stamp  # type: ignore[attr-defined]
    return float(stamp.sec + 1e-9 * stamp.nanosec)


@dataclass
class Outage:
    """One loss of the workstation, as seen in the rig's bag."""

    name: str
    lost_s: float  # wall time the workstation was lost (link down, half stopped)
    back_s: float  # wall time it was given back (link up, half started)


def _command_stamps(bag: Path) -> np.ndarray:
    from contiro_bringup.bag import read_messages

    return np.array([_stamp_s(m) for _, _, m in read_messages(bag, ['/servo/command'])])


def _plan_receipts(bag: Path) -> np.ndarray:
    """When the rig's recorder received each /planner/reference [s, system time]."""
    from contiro_bringup.bag import read_messages

    return np.array([1e-9 * ns for _, ns, _ in read_messages(bag, ['/planner/reference'])])


def _controller_said(bag: Path, after_s: float, before_s: float) -> list[str]:
    """The controller's /diagnostics messages (level WARN or ERROR) stamped in the window."""
    from contiro_bringup.bag import read_messages

    said = []
    for _, _, message in read_messages(bag, ['/diagnostics']):
        if not after_s <= _stamp_s(message) <= before_s:
            continue
        for status in message.status:
            level = status.level
            level = ord(level) if isinstance(level, bytes) else int(level)
            if 'controller' in status.name and level >= 1:
                said.append(status.message)
    return said


def _diagnostic_values(bag: Path, node: str) -> dict[str, str]:
    """The newest value of each key ``node`` reported on /diagnostics in ``bag``."""
    from contiro_bringup.bag import read_messages

    values: dict[str, str] = {}
    for _, _, message in read_messages(bag, ['/diagnostics']):
        for status in message.status:
            if status.name == f'/{node}':
                values.update({kv.key: kv.value for kv in status.values})
    return values


def _torque_changes(bag: Path) -> list[tuple[float, bool]]:
    """``(stamp_s, all_on)`` per /mock/servo_torque_enable message (Torque Enable of every
    servo as the mock's bus sees it)."""
    from contiro_bringup.bag import read_messages

    changes = []
    for _, _, message in read_messages(bag, ['/mock/servo_torque_enable']):
        values = list(message.position)
        changes.append((_stamp_s(message), len(values) >= 4 and all(v == 1.0 for v in values)))
    return changes


def _check_outage(bag: Path, outage: Outage, series: object, rig: object) -> dict[str, float]:
    """The rig's side of one outage; returns the measured figures."""
    from contiro_bringup.report import bending_tracking_error

    stamps = _command_stamps(bag)
    before = stamps[stamps < outage.back_s]
    assert before.size, f'{outage.name}: no command before the workstation came back'
    last_s = float(before.max())
    # From the last plan the rig received: a workstation being stopped still plans until its
    # replanner has gone (0.1-0.2 s), and the controller's timeouts count from that plan.
    plans = _plan_receipts(bag)
    last_plan_s = float(plans[plans < outage.back_s].max())
    stop_s = last_s - last_plan_s
    assert stop_s <= REFERENCE_TIMEOUT_S + INPUT_LOSS_STOP_S + SCHEDULING_S, (
        f'{outage.name}: commands went on {stop_s:.2f} s after the last plan'
    )
    assert stop_s >= REFERENCE_TIMEOUT_S - SCHEDULING_S, (
        f'{outage.name}: commands stopped {stop_s:.2f} s after the last plan, before the '
        f'reference timeout ({REFERENCE_TIMEOUT_S} s): the last plan was not followed'
    )
    torque = _torque_changes(bag)
    off = [t for t, on in torque if not on and last_s - 0.05 <= t <= outage.back_s + 1.0]
    assert off, f'{outage.name}: the servos were not turned off after the commands stopped'
    off_s = off[0] - last_s
    assert off_s <= COMMAND_TIMEOUT_S + KEEP_LAST_GOAL_S + 0.01 + SCHEDULING_S, off_s
    after = stamps[stamps > outage.back_s]
    assert after.size, f'{outage.name}: no command after the workstation came back'
    resume_s = float(after.min()) - outage.back_s
    # what /diagnostics said from the loss until the commands came back
    said = _controller_said(bag, outage.lost_s, float(after.min()))
    assert any('reference' in text or 'inputs lost' in text for text in said), (
        f'{outage.name}: the controller did not report the lost reference: {said}'
    )
    on = [t for t, on in torque if on and t >= outage.back_s]
    assert on, f'{outage.name}: the torque did not come back'
    times, error = bending_tracking_error(series, rig)  # type: ignore[arg-type]
    resumed = float(after.min())
    window = (times >= resumed + RECOVERED_WINDOW_S[0]) & (times <= resumed + RECOVERED_WINDOW_S[1])
    assert np.count_nonzero(window) > 10, f'{outage.name}: no plan after the resumption'
    recovered = float(np.sqrt(np.mean(np.sum(error[window] ** 2, axis=1))))
    assert recovered <= RECOVERED_BENDING_M, (
        f'{outage.name}: bending error {1e3 * recovered:.1f} mm RMS '
        f'{RECOVERED_WINDOW_S[0]}-{RECOVERED_WINDOW_S[1]} s after commands resumed'
    )
    return {
        'last_plan_s': last_plan_s - outage.lost_s,
        'stop_s': stop_s,
        'off_s': off_s,
        'resume_s': resume_s,
        'torque_on_s': on[0] - outage.back_s,
        'recovered_bending_mm': 1e3 * recovered,
    }


class SplitRun:
    """sim_split's two halves started as a user starts them, one per namespace; recorders on
    the rig. Every process is stopped by :meth:`stop` (the workstation first, then the rig,
    whose launcher stops the bridge first)."""

    def __init__(self, hosts: TwoHosts, work_dir: Path, rig_sets: list[str]) -> None:
        from contiro_bringup.demo import PORT_PARAMETERS

        self.hosts = hosts
        self.work_dir = work_dir
        self.env = dict(os.environ, PYTHONUNBUFFERED='1')
        self.device_dir = work_dir / 'dev'
        sets = ['--set', f'mock_hardware.device_dir={self.device_dir}', *rig_sets]
        for node, device in PORT_PARAMETERS.items():
            sets += ['--set', f'{node}.port={self.device_dir / device}']
        self.rig = self._process(
            'rig',
            hosts.rig,
            *_contiro('up', 'sim_split', '--host', 'rig', '--peer', hosts.workstation_ip),
            *sets,
            '--log-dir',
            str(work_dir / 'rig_logs'),
        )
        self.running = [self.rig]
        self.workstation_runs = 0
        self.workstation = self.start_workstation()

    def _process(self, name: str, namespace: str, *argv: str) -> NodeProcess:
        return NodeProcess(name, self.hosts.command(namespace, *argv), self.env, self.work_dir)

    def start_workstation(self) -> NodeProcess:
        self.workstation_runs += 1
        run = self.workstation_runs
        self.workstation = self._process(
            f'workstation{run}',
            self.hosts.workstation,
            *_contiro('up', 'sim_split', '--host', 'workstation', '--peer', self.hosts.rig_ip),
            '--log-dir',
            str(self.work_dir / f'workstation_logs{run}'),
        )
        self.running.append(self.workstation)
        return self.workstation

    def wait_up(self, timeout_s: float = 120.0) -> None:
        _wait_for_line(self.rig, 'graph sim_split@rig up', timeout_s)
        _wait_for_line(self.workstation, 'graph sim_split@workstation up', timeout_s)

    def stop_workstation(self) -> int:
        self.running.remove(self.workstation)
        return self.workstation.stop()

    def recorder(self, name: str, duration_s: float | None = None) -> NodeProcess:
        from contiro_bringup.demo import RECORDED_TOPICS

        extra = [] if duration_s is None else ['--duration', str(duration_s)]
        process = self._process(
            name,
            self.hosts.rig,
            *_contiro('bag', 'record', str(self.work_dir / name), *RECORDED_TOPICS, *extra),
        )
        self.running.append(process)
        _wait_for_line(process, 'recording to', 30.0)
        return process

    def stop(self) -> dict[str, int]:
        codes = {p.name: p.stop() for p in reversed(self.running)}
        self.running.clear()
        return codes

    def check_clean_stop(self, codes: dict[str, int]) -> None:
        assert all(code == 0 for code in codes.values()), f'exit codes {codes}\n' + '\n'.join(
            p.output()[-3000:] for p in (self.rig, self.workstation)
        )
        leftovers = subprocess.run(
            ['pgrep', '-f', str(self.device_dir)], capture_output=True, text=True, check=False
        ).stdout.split()
        assert not leftovers, f'processes left behind: {leftovers}'


@pytest.mark.ros
@pytest.mark.slow
def test_split_graph_tracks_as_on_one_host(hosts: TwoHosts, tmp_path: Path) -> None:
    """Normal running across the link, the moving slider on: test_graph.py's rates and bounds;
    the graph unseen from outside the namespaces; a clean stop of both halves."""
    from contiro_bringup.bag import read_messages
    from contiro_bringup.closed_loop import command_latencies_s
    from contiro_bringup.demo import RECORDED_TOPICS
    from contiro_bringup.report import load_series, summarize
    from contiro_model.rig import load_rig
    from contiro_planner.tasks import task_reference
    from contiro_ros_common.probe import RosProbe

    run = SplitRun(hosts, tmp_path, [])
    try:
        run.wait_up()
        # The graph is invisible from outside the namespaces (same domain, loopback here).
        probe = RosProbe('contiro_outside_probe')
        try:
            time.sleep(2.0)
            outside = {t: probe.publisher_count(t) for t in ('/servo/command', '/arm/state')}
        finally:
            probe.close()
        assert outside == {'/servo/command': 0, '/arm/state': 0}, outside
        normal = run.recorder('normal', RUN_S)
        assert normal.wait(RUN_S + 60.0) == 0, normal.output()
    finally:
        codes = run.stop()
    run.check_clean_stop(codes)

    rig = load_rig()
    bag = tmp_path / 'normal'
    counts: dict[str, int] = {}
    for topic, _, _ in read_messages(bag, list(RECORDED_TOPICS)):
        counts[topic] = counts.get(topic, 0) + 1
    for topic, nominal_hz in (
        ('/servo/command', 100.0),
        ('/arm/state', 100.0),
        ('/planner/reference', 20.0),
        ('/obstacles/odom', 2 * 20.0),
    ):
        rate = counts.get(topic, 0) / RUN_S
        assert rate >= 0.6 * nominal_hz, f'{topic}: {rate:.1f} Hz, counts {counts}'
    series = load_series(bag)
    summary = summarize(series, rig, task_reference({'task.kind': 'o'}, rig))
    latency = command_latencies_s(bag)
    print(
        f'\n[two hosts, O] tip vs plan RMSE {1e3 * summary["tracking_rmse_m"]:.1f} mm (bending '
        f'part {1e3 * summary["bending_rmse_m"]:.1f} mm), min clearance '
        f'{1e3 * summary["min_clearance_m"]:.1f} mm, contacts {summary["contact_samples"]}, '
        f'peak vibration {summary.get("peak_vibration_g", math.nan):.2f} g, state-to-command '
        f'latency p50 {1e3 * np.percentile(latency, 50):.1f} ms, plans '
        f'{counts.get("/planner/reference", 0) / RUN_S:.1f} Hz'
    )
    # one clock here (namespaces share it): the link's delay is all the stamps show
    controller = _diagnostic_values(bag, 'controller')
    planner = _diagnostic_values(bag, 'replanner')
    print(
        f'[two hosts] plans received {controller.get("reference_delay_min_ms")} ms (fastest) / '
        f'{controller.get("reference_delay_p50_ms")} ms (p50) after their stamps, /arm/state '
        f'{planner.get("state_delay_min_ms")} ms (fastest)'
    )
    assert 0.0 <= float(controller['reference_delay_min_ms']) < 20.0, controller
    assert 0.0 <= float(planner['state_delay_min_ms']) < 20.0, planner
    assert controller.get('reference_clock', 'ok') == 'ok', controller
    assert summary['contact_samples'] == 0, summary
    assert summary['bending_rmse_m'] <= _BOUNDS.bending_rmse_m, summary
    assert summary['tracking_rmse_m'] <= _BOUNDS.tip_rmse_m, summary
    assert summary['peak_vibration_g'] <= MAX_PEAK_VIBRATION_G, summary


@pytest.mark.ros
@pytest.mark.slow
def test_workstation_lost_keeps_the_arm_safe(hosts: TwoHosts, tmp_path: Path) -> None:
    """The link set down for LINK_DOWN_S, then the workstation half stopped and started again.
    The slider is parked (contiro_bringup.faults.parked_slider_overrides, as in the safety
    suite): without a planner nothing steers the arm clear of an obstacle that drives into it
    (with the slider moving, one run's held arm was reached by it 0.6 s into the outage)."""
    import yaml

    from contiro_bringup.bag import read_messages
    from contiro_bringup.faults import parked_slider_overrides
    from contiro_bringup.report import load_series
    from contiro_model.rig import load_rig

    parked = parked_slider_overrides()['mock_hardware']
    sets = []
    for name, value in parked.items():
        text = yaml.safe_dump(value, default_flow_style=True).strip()
        sets += ['--set', f'mock_hardware.{name}={text}']
    run = SplitRun(hosts, tmp_path, sets)
    outages: list[Outage] = []
    try:
        run.wait_up()
        recording = run.recorder('outages')
        time.sleep(3.0)
        lost = time.time()
        hosts.set_link(False)
        time.sleep(LINK_DOWN_S)
        back = time.time()
        hosts.set_link(True)
        outages.append(Outage('link down', lost, back))
        time.sleep(10.0)
        lost = time.time()
        assert run.stop_workstation() == 0, run.workstation.output()
        time.sleep(1.0)
        back = time.time()
        run.start_workstation()
        _wait_for_line(run.workstation, 'graph sim_split@workstation up', RESTART_BOUND_S)
        outages.append(Outage('workstation restarted', lost, back))
        time.sleep(10.0)
        assert recording.stop() == 0, recording.output()
        run.running.remove(recording)
    finally:
        codes = run.stop()
    run.check_clean_stop(codes)

    rig = load_rig()
    bag = tmp_path / 'outages'
    series = load_series(bag)
    assert series.contact_samples == 0, f'{series.contact_samples} contact samples'
    arm = np.array([m.position for _, _, m in read_messages(bag, ['/mock/arm_state'])])
    assert np.max(np.hypot(arm[:, 0], arm[:, 1])) < rig.max_bending_rad + 0.02
    for outage in outages:
        figures = _check_outage(bag, outage, series, rig)
        print(
            f'[two hosts, {outage.name}] last plan {figures["last_plan_s"]:.2f} s after the loss, '
            f'last command {figures["stop_s"]:.2f} s after it, '
            f'servos off {figures["off_s"]:.2f} s after it; back: commands in '
            f'{figures["resume_s"]:.2f} s, torque on in {figures["torque_on_s"]:.2f} s, bending '
            f'error {figures["recovered_bending_mm"]:.1f} mm RMS {RECOVERED_WINDOW_S[0]}-'
            f'{RECOVERED_WINDOW_S[1]} s later'
        )
        if outage.name == 'link down':
            assert figures['resume_s'] <= RESUME_BOUND_S, figures
