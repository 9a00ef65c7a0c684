"""colcon builds every package of src/ like a rig user's ROS install would, and every node
executable lands in install/<pkg>/lib/<pkg>/ where `ros2 run` looks for it."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = sorted(p.parent for p in (REPO / 'src').glob('*/package.xml'))


def console_scripts(setup_py: Path) -> list[str]:
    """The console-script names declared in a setup.py (read statically, not executed)."""
    tree = ast.parse(setup_py.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'entry_points':
            entry_points = ast.literal_eval(node.value)
            return [line.split('=')[0].strip() for line in entry_points.get('console_scripts', [])]
    return []


def test_every_package_declares_its_executables() -> None:
    names = {p.name for p in PACKAGES}
    assert {
        'contiro_model',
        'contiro_drivers',
        'contiro_perception',
        'contiro_planner',
        'contiro_control',
        'contiro_mock_hardware',
        'contiro_bringup',
    } <= names
    expected = {
        'hcsr04_node',
        'gy95t_node',
        'encoder_node',
        'dynamixel_bridge',
        'observer_node',
        'replanner_node',
        'controller_node',
        'mock_hardware_node',
        'contiro',
    }
    declared = {s for p in PACKAGES for s in console_scripts(p / 'setup.py')}
    assert expected <= declared


@pytest.mark.slow
def test_colcon_build_installs_every_executable(tmp_path: Path) -> None:
    colcon = shutil.which('colcon', path=str(Path(sys.executable).parent)) or shutil.which('colcon')
    assert colcon, 'colcon is not installed in the environment'
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}:{os.environ["PATH"]}')
    result = subprocess.run(
        [
            colcon,
            '--log-base',
            str(tmp_path / 'log'),
            'build',
            '--base-paths',
            str(REPO / 'src'),
            '--build-base',
            str(tmp_path / 'build'),
            '--install-base',
            str(tmp_path / 'install'),
            '--event-handlers',
            'console_direct-',
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    for package in PACKAGES:
        install = tmp_path / 'install' / package.name
        marker = install / 'share' / 'ament_index' / 'resource_index' / 'packages' / package.name
        assert marker.is_file(), f'{package.name}: ament index marker missing'
        assert (install / 'share' / package.name / 'package.xml').is_file()
        for script in console_scripts(package / 'setup.py'):
            path = install / 'lib' / package.name / script
            assert path.is_file(), f'{package.name}: {script} not installed in lib/{package.name}'
            assert os.access(path, os.X_OK), f'{path} is not executable'
    rig = tmp_path / 'install' / 'contiro_bringup' / 'share' / 'contiro_bringup' / 'config'
    assert (rig / 'rig.yaml').is_file(), 'rig.yaml is not installed with contiro_bringup'
