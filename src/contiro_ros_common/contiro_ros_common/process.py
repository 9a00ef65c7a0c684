"""Run node executables as real processes, and keep DDS private to this machine and run.

Used by the graph launcher (``contiro up``) and by the integration tests:
- :func:`reserve_domain_id` picks a ROS_DOMAIN_ID no other contiro run on this machine holds
  (a loopback TCP port per domain acts as the lock, held while the returned object lives);
- :func:`ros_environment` gives the environment every child gets: that domain, LOCALHOST
  discovery (DDS never leaves loopback), unbuffered output;
- :class:`NodeProcess` starts one executable in its own process group, keeps its output in a
  log file, and stops it with SIGINT, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

_LOCK_PORT_BASE = 32768  # same scheme as ament_cmake_ros' domain_coordinator
_DOMAIN_RANGE = range(1, 101)


@dataclass
class DomainReservation:
    """A ROS_DOMAIN_ID held for this process's lifetime (or until ``release``)."""

    domain_id: int
    _socket: socket.socket

    def release(self) -> None:
        self._socket.close()


def reserve_domain_id(preferred: int | None = None) -> DomainReservation:
    """Reserve a free ROS domain id in 1..100 by binding its loopback lock port."""
    candidates = list(_DOMAIN_RANGE)
    if preferred is not None and preferred in _DOMAIN_RANGE:
        candidates.remove(preferred)
        candidates.insert(0, preferred)
    else:
        # Spread parallel runs: start the scan at a pid-dependent place.
        start = os.getpid() % len(candidates)
        candidates = candidates[start:] + candidates[:start]
    for domain_id in candidates:
        lock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            lock.bind(('127.0.0.1', _LOCK_PORT_BASE + domain_id))
        except OSError:
            lock.close()
            continue
        lock.listen(1)
        return DomainReservation(domain_id, lock)
    raise RuntimeError('no free ROS_DOMAIN_ID in 1..100 on this machine')


def ros_environment(domain_id: int, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for a child node: private domain, loopback-only discovery."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)  # deprecated on Jazzy; the range above replaces it
    env['PYTHONUNBUFFERED'] = '1'
    # Many numpy processes share 2 cores: threaded BLAS only adds contention.
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
    if extra:
        env.update(extra)
    return env


def process_cpu_time_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` [s], from ``/proc/<pid>/stat``.

    Returns NaN when the process is gone. Fields 14 and 15 (utime, stime) are in clock ticks;
    the command name (field 2) may hold spaces, so the line is split after its closing ')'.
    """
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return float('nan')
    fields = text.rsplit(')', 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])
    return ticks / os.sysconf('SC_CLK_TCK')


class NodeProcess:
    """One node executable as a child process with its output kept in a log file."""

    def __init__(
        self,
        name: str,
        command: Sequence[str],
        env: Mapping[str, str],
        log_dir: str | Path | None = None,
    ) -> None:
        self.name = name
        self.command = list(command)
        directory = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp('-contiro'))
        directory.mkdir(parents=True, exist_ok=True)
        self.log_path = directory / f'{name}.log'
        self._log = open(self.log_path, 'wb')  # noqa: SIM115 - closed in stop()
        self._process = subprocess.Popen(
            self.command,
            env=dict(env),
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # own process group: signals reach the node, not us
        )

    @property
    def pid(self) -> int:
        return self._process.pid

    @property
    def returncode(self) -> int | None:
        return self._process.poll()

    def is_running(self) -> bool:
        return self._process.poll() is None

    def cpu_time_s(self) -> float:
        """User + system CPU time the node process has used so far [s] (Linux /proc)."""
        return process_cpu_time_s(self._process.pid)

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(encoding='utf-8', errors='replace')

    def signal(self, signum: int) -> None:
        if self.is_running():
            os.killpg(self._process.pid, signum)

    def stop(self, sigint_timeout_s: float = 10.0, sigterm_timeout_s: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL the process group; return the exit code."""
        if self._log.closed:  # stopped before
            code = self._process.returncode
            return int(code) if code is not None else -1
        for signum, timeout in (
            (signal.SIGINT, sigint_timeout_s),
            (signal.SIGTERM, sigterm_timeout_s),
        ):
            if not self.is_running():
                break
            try:
                os.killpg(self._process.pid, signum)
            except ProcessLookupError:
                break
            try:
                self._process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
        if self.is_running():
            try:
                os.killpg(self._process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._process.wait(timeout=5.0)
        # Anything else left in the group (a child of the node) goes too.
        try:
            os.killpg(self._process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self._log.close()
        code = self._process.returncode
        return int(code) if code is not None else -1

    def wait(self, timeout_s: float) -> int | None:
        try:
            return self._process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None


def wait_until(predicate: object, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Poll ``predicate()`` until it is true or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(poll_s)
    return bool(predicate())  # type: ignore[operator]


def config_dir() -> Path:
    """The directory holding rig.yaml and the node YAMLs (source tree or installed share)."""
    from contiro_model.rig import default_rig_path

    return default_rig_path().parent


def node_command(
    executable: str,
    params_files: Sequence[str | Path] = (),
    parameters: Mapping[str, object] | None = None,
    node_name: str | None = None,
    remaps: Mapping[str, str] | None = None,
) -> list[str]:
    """``<exe> --ros-args --params-file ... -p k:=v -r __node:=name`` for a node executable.

    The executable is looked up next to the running interpreter first (the project's venv),
    then on PATH, then where ``ros2 run`` finds it in a sourced colcon workspace
    (``<prefix>/lib/<package>/<executable>`` for each prefix of ``AMENT_PREFIX_PATH``).
    """
    resolved = find_executable(executable)
    if resolved is None:
        raise FileNotFoundError(f'node executable {executable!r} not found')
    command = [resolved, '--ros-args']
    for path in params_files:
        command += ['--params-file', str(path)]
    # A bare `-p key:=v` is a wildcard rule and loses to a node-scoped YAML value: scope it.
    scope = f'{node_name}:' if node_name else ''
    for key, value in (parameters or {}).items():
        command += ['-p', f'{scope}{key}:={_param_literal(value)}']
    if node_name:
        command += ['-r', f'__node:={node_name}']
    for old, new in (remaps or {}).items():
        command += ['-r', f'{old}:={new}']
    return command


def find_executable(executable: str) -> str | None:
    """The path of a node executable (see :func:`node_command`), None when there is none."""
    import shutil
    import sys

    local = Path(sys.executable).parent / executable
    if local.exists():
        return str(local)
    on_path = shutil.which(executable)
    if on_path is not None:
        return on_path
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        for candidate in sorted(Path(prefix).glob(f'lib/*/{executable}')):
            if candidate.is_file() and os.access(candidate, os.X_OK):
                return str(candidate)
    return None


def _param_literal(value: object) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | tuple):
        return '[' + ','.join(_param_literal(v) for v in value) + ']'
    return str(value)
