"""contiro_ros_common.process: node command lines and where their executables are found."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from contiro_ros_common.process import find_executable, node_command


def _executable(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text('#!/bin/sh\n')
    path.chmod(0o755)
    return path


def test_a_sourced_workspace_executable_is_found_as_ros2_run_finds_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Not next to the interpreter, not on PATH: <prefix>/lib/<package>/<exe> of a colcon
    install (AMENT_PREFIX_PATH, as `source install/setup.bash` sets it)."""
    first = tmp_path / 'install' / 'contiro_demo'
    second = tmp_path / 'install' / 'contiro_other'
    wanted = _executable(second / 'lib' / 'contiro_other' / 'contiro_test_only_node')
    (first / 'lib').mkdir(parents=True)
    monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join([str(first), str(second)]))
    monkeypatch.setenv('PATH', str(tmp_path / 'empty'))
    assert find_executable('contiro_test_only_node') == str(wanted)
    command = node_command('contiro_test_only_node', node_name='x', parameters={'rate_hz': 5.0})
    assert command == [str(wanted), '--ros-args', '-p', 'x:rate_hz:=5.0', '-r', '__node:=x']


def test_a_file_that_is_not_executable_is_not_taken(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    prefix = tmp_path / 'install' / 'pkg'
    plain = prefix / 'lib' / 'pkg' / 'contiro_test_only_node'
    plain.parent.mkdir(parents=True)
    plain.write_text('not a program\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    monkeypatch.setenv('PATH', str(tmp_path / 'empty'))
    assert find_executable('contiro_test_only_node') is None
    with pytest.raises(FileNotFoundError, match='contiro_test_only_node'):
        node_command('contiro_test_only_node')


def test_the_executable_beside_the_interpreter_comes_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The project's venv (bin/ beside sys.executable) wins over PATH and the workspace."""
    import sys

    venv = _executable(tmp_path / 'venv' / 'bin' / 'contiro_test_only_node')
    on_path = _executable(tmp_path / 'path' / 'contiro_test_only_node')
    _executable(tmp_path / 'install' / 'pkg' / 'lib' / 'pkg' / 'contiro_test_only_node')
    monkeypatch.setattr(sys, 'executable', str(tmp_path / 'venv' / 'bin' / 'python3'))
    monkeypatch.setenv('PATH', str(on_path.parent))
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path / 'install' / 'pkg'))
    assert find_executable('contiro_test_only_node') == str(venv)
    venv.unlink()
    assert find_executable('contiro_test_only_node') == str(on_path)
