"""Every import of a package's code is declared in its package.xml, under the rosdep key that
installs it, so `rosdep install --from-paths src --ignore-src` on a full ROS install brings
everything the nodes import (and nothing is declared that no code imports). contiro_bringup
also depends on every package whose executables its graph files start.

The imports are read statically (ast), including those inside functions: a node that imports
matplotlib only when it writes a report still needs it at run time.
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = sorted(p.parent.name for p in (REPO / 'src').glob('*/package.xml'))

#: Top-level Python module -> its rosdep key (ros/rosdistro rosdep/python.yaml for the PyPI
#: ones, the ROS package's name for ROS packages). A module missing here fails the test: add
#: its key, looked up in rosdistro, rather than leaving rosdep blind to it.
ROSDEP_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'numba': 'python3-numba',
    'serial': 'python3-serial',
    'casadi': 'casadi-pip',
    'rosbags': 'python3-rosbags-pip',
    'mujoco': 'python3-mujoco-pip',
    'dynamixel_sdk': 'dynamixel_sdk',
    'rclpy': 'rclpy',
    'ament_index_python': 'ament_index_python',
    'builtin_interfaces': 'builtin_interfaces',
    'std_msgs': 'std_msgs',
    'std_srvs': 'std_srvs',
    'sensor_msgs': 'sensor_msgs',
    'geometry_msgs': 'geometry_msgs',
    'nav_msgs': 'nav_msgs',
    'trajectory_msgs': 'trajectory_msgs',
    'visualization_msgs': 'visualization_msgs',
    'diagnostic_msgs': 'diagnostic_msgs',
    'rosgraph_msgs': 'rosgraph_msgs',
    'rcl_interfaces': 'rcl_interfaces',
    'tf2_msgs': 'tf2_msgs',
    'lifecycle_msgs': 'lifecycle_msgs',
    'launch': 'launch',
    'launch_ros': 'launch_ros',
    'tqdm': 'python3-tqdm',
    # the chunk codecs rosbags installs with itself (bag_recover decompresses with them)
    'lz4': 'python3-rosbags-pip',
    'backports': 'python3-rosbags-pip',  # backports.zstd, before Python 3.14
    'compression': 'python3-rosbags-pip',  # compression.zstd: stdlib from Python 3.14
}
#: Imported inside a try whose except falls back without it: not required at run time.
OPTIONAL = {('contiro_model', 'ament_index_python')}
#: No rosdep key exists (rosdistro has none): installed with pip, as docs/architecture.md says.
#: Only the optional live view (viewer_node) imports it.
NO_ROSDEP_KEY = {'foxglove': 'foxglove-sdk'}


def imported_modules(package: str) -> set[str]:
    """Top-level names of every module the package's code imports (relative imports left out)."""
    names: set[str] = set()
    root = REPO / 'src' / package
    for path in [*(root / package).rglob('*.py'), *(root / 'launch').glob('*.py')]:
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split('.')[0])
    return names


def declared(package: str, *kinds: str) -> set[str]:
    tree = ET.parse(REPO / 'src' / package / 'package.xml')
    return {e.text.strip() for kind in kinds for e in tree.getroot().iter(kind) if e.text}


def required_keys(package: str) -> set[str]:
    keys = set()
    unknown = []
    for module in imported_modules(package):
        if module in sys.stdlib_module_names or module == '__future__':
            continue
        if module == package or (package, module) in OPTIONAL or module in NO_ROSDEP_KEY:
            continue
        if module in PACKAGES:
            keys.add(module)
        elif module in ROSDEP_KEYS:
            keys.add(ROSDEP_KEYS[module])
        else:
            unknown.append(module)
    assert not unknown, f'{package} imports {sorted(unknown)}: add their rosdep keys (ROSDEP_KEYS)'
    if package == 'contiro_bringup':
        keys |= graph_packages()  # it starts their executables
    return keys


def graph_packages() -> set[str]:
    """The packages whose executables the shipped graph files start."""
    import yaml

    return {
        node['package']
        for path in (REPO / 'config' / 'graphs').glob('*.yaml')
        for node in yaml.safe_load(path.read_text(encoding='utf-8'))['nodes']
    }


@pytest.mark.parametrize('package', PACKAGES)
def test_every_import_is_an_exec_depend(package: str) -> None:
    missing = required_keys(package) - declared(package, 'exec_depend', 'depend')
    assert not missing, f'{package}/package.xml lacks <exec_depend> for {sorted(missing)}'


@pytest.mark.parametrize('package', PACKAGES)
def test_no_exec_depend_is_left_unused(package: str) -> None:
    extra = declared(package, 'exec_depend') - required_keys(package)
    assert not extra, f'{package}/package.xml declares {sorted(extra)}, which no code imports'
