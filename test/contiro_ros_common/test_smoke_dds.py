"""Two node processes exchange messages over real DDS (Fast DDS, loopback, private domain)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

SMOKE = Path(__file__).resolve().parents[1] / 'support' / 'smoke_nodes.py'


@pytest.mark.ros
def test_two_processes_exchange_messages(launcher) -> None:
    assert launcher.env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert launcher.env['ROS_DOMAIN_ID'] == os.environ['ROS_DOMAIN_ID']
    listener = launcher.start('listener', '', command=[sys.executable, str(SMOKE), 'listener'])
    launcher.start('talker', '', command=[sys.executable, str(SMOKE), 'talker'])
    code = listener.wait(timeout_s=30.0)
    output = listener.output()
    assert code == 0, f'listener exit {code}:\n{output}'
    heard = [line for line in output.splitlines() if line.startswith('heard: hello')]
    assert len(heard) >= 5


@pytest.mark.ros
def test_probe_sees_a_process_publish(launcher, probe) -> None:
    from std_msgs.msg import String

    recording = probe.record('/smoke/chatter', String)
    launcher.start('talker', '', command=[sys.executable, str(SMOKE), 'talker'])
    from contiro_ros_common.process import wait_until

    assert wait_until(lambda: recording.count() >= 3, timeout_s=20.0)
    assert recording.last().data.startswith('hello ')
