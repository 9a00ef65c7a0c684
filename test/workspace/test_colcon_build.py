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
    _colcon(
        tmp_path,
        '--log-base',
        str(tmp_path / 'log'),
        'build',
        '--base-paths',
        str(REPO / 'src'),
        '--build-base',
        str(tmp_path / 'build'),
        '--install-base',
        str(tmp_path / 'install'),
    )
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


def _workspace(tmp_path: Path, only: str | None = None) -> Path:
    """A normal colcon workspace, ``ws/src/contiro`` holding the repository's tracked files (as
    a user's clone), with ``ws/config/rig.yaml`` a file of the user's own. ``only``: every
    other package ignored (COLCON_IGNORE), as ``--packages-select`` would."""
    ws = tmp_path / 'ws'
    clone = ws / 'src' / 'contiro'
    listed = subprocess.run(
        ['git', 'ls-files', '-z'], cwd=REPO, capture_output=True, check=True
    ).stdout.decode()
    for name in filter(None, listed.split('\0')):
        source, target = REPO / name, clone / name
        if not source.exists() and not source.is_symlink():
            continue  # deleted in the working tree
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target, follow_symlinks=False)
    if only is not None:
        for package in PACKAGES:
            if package.name != only:
                (clone / 'src' / package.name / 'COLCON_IGNORE').touch()
    (ws / 'config').mkdir()
    (ws / 'config' / 'rig.yaml').write_text("# the user's own file\n")
    return ws


def _colcon(cwd: Path, *arguments: str) -> None:
    """Run ``colcon ARGUMENTS`` (the verb among them) in ``cwd``; fail with its output."""
    colcon = shutil.which('colcon', path=str(Path(sys.executable).parent)) or shutil.which('colcon')
    assert colcon, 'colcon is not installed in the environment'
    env = dict(os.environ, PATH=f'{Path(sys.executable).parent}:{os.environ["PATH"]}')
    result = subprocess.run(
        [colcon, *arguments, '--event-handlers', 'console_direct-'],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]


@pytest.mark.slow
def test_symlink_install_writes_nothing_outside_build_and_install(tmp_path: Path) -> None:
    """`colcon build --symlink-install` in a normal workspace: build/, install/ and log/ appear,
    nothing else; the user's ws/config/rig.yaml is left alone (data files named outside their
    package once made colcon replace it with a symlink); the source tree gains no file; the
    installed config links back to the source, so an edit there takes effect."""
    ws = _workspace(tmp_path)
    sources_before = sorted(p.relative_to(ws) for p in (ws / 'src').rglob('*'))
    _colcon(ws, 'build', '--symlink-install')
    assert sorted(p.name for p in ws.iterdir()) == ['build', 'config', 'install', 'log', 'src']
    assert [p.name for p in (ws / 'config').iterdir()] == ['rig.yaml']
    assert (ws / 'config' / 'rig.yaml').read_text() == "# the user's own file\n"
    assert not (ws / 'config' / 'rig.yaml').is_symlink()
    sources_after = sorted(p.relative_to(ws) for p in (ws / 'src').rglob('*'))
    assert sources_after == sources_before
    installed = ws / 'install' / 'contiro_bringup' / 'share' / 'contiro_bringup' / 'config'
    assert (installed / 'rig.yaml').resolve() == (ws / 'src' / 'contiro' / 'config' / 'rig.yaml')
    assert (installed / 'graphs' / 'sim.yaml').is_file()


@pytest.mark.slow
def test_rig_yaml_is_found_without_bringup_and_colcon_test_runs(tmp_path: Path) -> None:
    """A workspace that builds contiro_model alone (and not contiro_bringup, which installs the
    node YAMLs): the installed contiro_model finds rig.yaml in its own share, and `colcon test`
    runs its tests."""
    ws = _workspace(tmp_path, only='contiro_model')
    _colcon(ws, 'build')
    install = ws / 'install' / 'contiro_model'
    assert not (ws / 'install' / 'contiro_bringup').exists()
    site = next(install.glob('lib/python3*/site-packages'))
    env = {
        key: value
        for key, value in os.environ.items()
        if key not in ('CONTIRO_CONFIG_DIR', 'AMENT_PREFIX_PATH', 'PYTHONPATH')
    }
    env.update(PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(install))
    result = subprocess.run(
        [
            sys.executable,
            '-c',
            'import contiro_model.rig as r; print(r.__file__); print(r.default_rig_path()); '
            'print(r.load_rig().arm_length_m)',
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    module, found, length = result.stdout.split()
    assert Path(module).is_relative_to(install), f'imported {module}, not the installed copy'
    assert Path(found) == install / 'share' / 'contiro_model' / 'config' / 'rig.yaml'
    assert float(length) == pytest.approx(0.6)

    # colcon test runs the package's own tests (src/contiro_model/test -> test/contiro_model)
    # against the installed copy
    _colcon(ws, 'test')
    import xml.etree.ElementTree as ET

    suite = ET.parse(ws / 'build' / 'contiro_model' / 'pytest.xml').getroot()
    if suite.tag == 'testsuites':
        suite = suite[0]
    counts = {key: int(suite.get(key, '0')) for key in ('tests', 'failures', 'errors')}
    expected = len(list((REPO / 'test' / 'contiro_model').glob('test_*.py')))
    assert counts['tests'] >= 10 * expected, counts  # every module's tests, not a stand-in
    assert counts['failures'] == counts['errors'] == 0, counts
