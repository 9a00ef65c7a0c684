"""Test-session isolation for contiro.

Every pytest session reserves its own ROS_DOMAIN_ID and keeps DDS discovery on loopback
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), so parallel runs never see each other and nothing
leaves the machine. Fixtures start node executables as real processes and stop them cleanly.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from contiro_ros_common.process import (
    NodeProcess,
    node_command,
    reserve_domain_id,
    ros_environment,
)

_DOMAIN = reserve_domain_id()
os.environ['ROS_DOMAIN_ID'] = str(_DOMAIN.domain_id)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)

REPO = Path(__file__).resolve().parent
CONFIG = REPO / 'config'


@pytest.fixture(scope='session')
def ros_domain_id() -> int:
    return _DOMAIN.domain_id


@pytest.fixture
def ros_env(ros_domain_id: int, tmp_path: Path) -> dict[str, str]:
    """Environment for child nodes: the session's domain, loopback only, per-test pty dir."""
    return ros_environment(ros_domain_id, {'CONTIRO_CONFIG_DIR': str(CONFIG)})


class Launcher:
    """Starts node processes for one test and stops all of them at teardown."""

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env = env
        self.log_dir = log_dir
        self.processes: list[NodeProcess] = []

    def start(
        self,
        name: str,
        executable: str,
        params_files: tuple[str | Path, ...] = (),
        parameters: dict[str, object] | None = None,
        command: list[str] | None = None,
    ) -> NodeProcess:
        argv = command or node_command(
            executable, params_files=params_files, parameters=parameters, node_name=name
        )
        process = NodeProcess(name, argv, self.env, self.log_dir)
        self.processes.append(process)
        return process

    def stop_all(self) -> dict[str, int]:
        return {p.name: p.stop() for p in reversed(self.processes)}


@pytest.fixture
def launcher(
    ros_env: dict[str, str], tmp_path: Path, request: pytest.FixtureRequest
) -> Iterator[Launcher]:
    launch = Launcher(ros_env, tmp_path / 'logs')
    yield launch
    failed = getattr(request.node, 'rep_call', None)
    if failed is not None and failed.failed:
        # where each node still running is, in its log (node_main.enable_stack_dump)
        from contiro_ros_common.node_main import STACK_DUMP_SIGNAL

        for process in launch.processes:
            process.signal(STACK_DUMP_SIGNAL)
        time.sleep(0.5)
    codes = launch.stop_all()
    if failed is not None and failed.failed:
        for process in launch.processes:
            print(f'\n----- output of {process.name} (exit {codes[process.name]}) -----')
            print(process.output()[-6000:])
    leftovers = [p.name for p in launch.processes if p.is_running()]
    assert not leftovers, f'processes left behind: {leftovers}'


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    report = yield
    if report.when == 'call':
        item.rep_call = report  # type: ignore[attr-defined]
    return report


@pytest.fixture
def probe() -> Iterator[object]:
    from contiro_ros_common.probe import RosProbe

    watcher = RosProbe()
    yield watcher
    watcher.close()
