"""run_node: the executor choice, the start-up refusal, clean SIGINT with either executor, and
the opt-in profile dump."""

from __future__ import annotations

import pstats
import sys
import time
from pathlib import Path

import pytest

from contiro_ros_common.node_main import EXECUTOR_ENV, PROFILE_ENV, StartupError, make_executor
from contiro_ros_common.process import NodeProcess, process_cpu_time_s, wait_until

SMOKE = Path(__file__).resolve().parents[1] / 'support' / 'smoke_nodes.py'


def test_an_unknown_executor_is_refused_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(EXECUTOR_ENV, 'turbo')
    with pytest.raises(StartupError, match="CONTIRO_EXECUTOR='turbo'"):
        make_executor()


@pytest.mark.ros
@pytest.mark.parametrize('kind', ['events', 'classic'])
def test_talker_serves_and_stops_on_sigint(launcher, probe, tmp_path: Path, kind: str) -> None:
    from std_msgs.msg import String

    recording = probe.record('/smoke/chatter', String)
    env = dict(launcher.env, **{EXECUTOR_ENV: kind, PROFILE_ENV: str(tmp_path / 'prof')})
    talker = NodeProcess('talker', [sys.executable, str(SMOKE), 'talker'], env, tmp_path)
    launcher.processes.append(talker)
    # the 20 Hz timer runs and its messages arrive: the executor dispatches timers
    assert wait_until(lambda: recording.count() >= 5, timeout_s=20.0), talker.output()
    assert talker.stop() == 0, talker.output()
    # the profile of the spinning thread was written on the way out and names the callback
    stats = pstats.Stats(str(tmp_path / 'prof' / 'smoke_talker.prof'))
    assert any(name == '_tick' for (_file, _line, name) in stats.stats)  # type: ignore[attr-defined]


@pytest.mark.ros
def test_a_bad_executor_setting_exits_2_with_the_reason(launcher, tmp_path: Path) -> None:
    env = dict(launcher.env, **{EXECUTOR_ENV: 'turbo'})
    talker = NodeProcess('talker', [sys.executable, str(SMOKE), 'talker'], env, tmp_path)
    launcher.processes.append(talker)
    deadline = time.monotonic() + 30.0
    while talker.is_running() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert talker.returncode == 2
    assert "CONTIRO_EXECUTOR='turbo'" in talker.output()


def test_cpu_time_of_this_process_grows_with_work() -> None:
    import os

    before = process_cpu_time_s(os.getpid())
    started = time.process_time()
    while time.process_time() - started < 0.1:
        pass
    assert process_cpu_time_s(os.getpid()) - before >= 0.05


def test_cpu_time_of_a_missing_process_is_nan() -> None:
    import math

    assert math.isnan(process_cpu_time_s(2**22 + 12345))


def test_without_a_stderr_descriptor_the_classic_executor_is_used(
    capsys: pytest.CaptureFixture[str],
) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        executor = make_executor('events', context=context)
        assert isinstance(executor, SingleThreadedExecutor)
        executor.shutdown()
    finally:
        rclpy.try_shutdown(context=context)


def test_the_stop_request_raises_in_start_up_flags_while_spinning_and_ignores_while_stopping() -> (
    None
):
    import signal

    from contiro_ros_common.node_main import StopRequest

    stop = StopRequest()
    with pytest.raises(KeyboardInterrupt):  # start-up may take long: Ctrl-C ends it
        stop(signal.SIGINT, None)
    stop.phase = 'spinning'
    stop(signal.SIGTERM, None)  # only a flag: no exception inside a running callback
    assert stop.event.is_set()
    with pytest.raises(KeyboardInterrupt):  # a second one: the loop did not return (hung)
        stop(signal.SIGINT, None)
    stop.phase = 'stopping'
    stop(signal.SIGINT, None)  # the safe stop is not cut short
    assert stop.signals_received == 4


def test_sigusr1_writes_every_thread_stack_and_the_process_carries_on(tmp_path: Path) -> None:
    import signal
    import subprocess

    # a thread stuck on a lock, the case the dump is for
    script = (
        'import threading, time\n'
        'from contiro_ros_common.node_main import enable_stack_dump\n'
        'assert enable_stack_dump()\n'
        'lock = threading.Lock(); lock.acquire()\n'
        'def stuck_on_the_lock(): lock.acquire()\n'
        'threading.Thread(target=stuck_on_the_lock, daemon=True).start()\n'
        'print("ready", flush=True)\n'
        'time.sleep(30)\n'
    )
    log = tmp_path / 'out.log'
    with open(log, 'wb') as out:
        child = subprocess.Popen([sys.executable, '-c', script], stdout=out, stderr=out)
        try:
            assert wait_until(lambda: 'ready' in log.read_text(), timeout_s=20.0), log.read_text()
            child.send_signal(signal.SIGUSR1)
            assert wait_until(lambda: 'stuck_on_the_lock' in log.read_text(), timeout_s=5.0), (
                log.read_text()
            )
            time.sleep(0.2)
            assert child.poll() is None, 'the dump ended the process'
        finally:
            child.kill()
            child.wait()
