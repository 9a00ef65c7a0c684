"""House rule: algorithms are ROS-free. Only node files (*_node.py, ros_*.py) and the two ROS
packages (contiro_ros_common, contiro_bringup) may import rclpy or message packages."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ROS_MODULES = (
    'rclpy',
    'std_msgs',
    'sensor_msgs',
    'geometry_msgs',
    'nav_msgs',
    'trajectory_msgs',
    'visualization_msgs',
    'diagnostic_msgs',
    'rosgraph_msgs',
    'rcl_interfaces',
    'std_srvs',
    'builtin_interfaces',
    'contiro_ros_common',
)


def imported_roots(path: Path) -> set[str]:
    roots: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split('.')[0])
    return roots


def ros_free_modules() -> list[Path]:
    modules = []
    for package in (REPO / 'src').iterdir():
        if package.name in ('contiro_ros_common', 'contiro_bringup'):
            continue
        for path in (package / package.name).rglob('*.py'):
            if path.name.endswith('_node.py') or path.name.startswith('ros_'):
                continue
            modules.append(path)
    return modules


def test_core_modules_do_not_import_ros() -> None:
    modules = ros_free_modules()
    assert any(p.name == 'rig.py' for p in modules)
    offenders = {
        str(p.relative_to(REPO)): sorted(imported_roots(p) & set(ROS_MODULES)) for p in modules
    }
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f'ROS imports in ROS-free modules: {offenders}'
