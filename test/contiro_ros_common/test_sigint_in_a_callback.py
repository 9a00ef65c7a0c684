"""SIGINT that lands inside a running timer callback: exit 0, no traceback, no [FATAL].

The graph test (test_clean_shutdown.py) stops real nodes, whose callbacks are short, so a
signal rarely lands inside one. Here a node is inside a publishing callback most of the time
(``busy_node.py``), with either executor, several times over: with rclpy's own signal handlers
(context shut down under the callback) or Python's default SIGINT (KeyboardInterrupt raised in
it) this logged ``[FATAL] Exception in 'timers' callback`` nearly every time.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

import pytest

from contiro_ros_common.node_main import EXECUTOR_ENV
from contiro_ros_common.process import NodeProcess, wait_until

BUSY = Path(__file__).resolve().parent / 'busy_node.py'
FORBIDDEN = ('Traceback', 'Exception', '[FATAL]')


@pytest.mark.ros
@pytest.mark.parametrize('kind', ['events', 'classic'])
@pytest.mark.parametrize('attempt', range(3))
def test_sigint_inside_a_publishing_callback_is_clean(
    launcher, probe, tmp_path: Path, kind: str, attempt: int
) -> None:
    from std_msgs.msg import String

    recording = probe.record('/smoke/busy', String)
    env = dict(launcher.env, **{EXECUTOR_ENV: kind})
    node = NodeProcess(f'busy_{attempt}', [sys.executable, str(BUSY)], env, tmp_path)
    launcher.processes.append(node)
    assert wait_until(lambda: recording.count() >= 50, timeout_s=30.0), node.output()
    node.signal(signal.SIGINT)
    code = node.wait(15.0)
    output = node.output()
    assert code == 0, f'exit {code} after SIGINT:\n{output[-4000:]}'
    found = [word for word in FORBIDDEN if word in output]
    assert not found, f'{found} after SIGINT:\n{output[-4000:]}'
