"""Package definition for contiro_bringup (ament_python; also pip-installable)."""

import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'contiro_bringup'

data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
]

# The repository-level config/ (rig.yaml, node YAMLs, graphs) is installed with bringup so
# `ros2 run` users find it under share/contiro_bringup/config. It is reached through the
# package's own config/ (a symlink to ../../config): a data file named outside the package
# (../../config/...) made `colcon build --symlink-install` write symlinks to <workspace>/config,
# replacing a user's files there.
_config = 'config'
data_files += [
    (os.path.join('share', package_name, 'config'), glob(os.path.join(_config, '*.yaml'))),
    (
        os.path.join('share', package_name, 'config', 'graphs'),
        glob(os.path.join(_config, 'graphs', '*.yaml')),
    ),
    (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=data_files,
    install_requires=['setuptools'],
    # colcon test runs pytest in this directory on test/ (a symlink to the repository's
    # test/<package>); the shared fixtures are in the repository's conftest.py
    extras_require={'test': ['pytest']},
    zip_safe=False,
    maintainer='contiro developers',
    maintainer_email='dev@contiro.invalid',
    description='Graph launcher, rosbag2 record and replay, the demo run and its report',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'contiro = contiro_bringup.cli:main',
            'viewer_node = contiro_bringup.viewer_node:main',
        ]
    },
)
