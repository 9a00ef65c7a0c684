"""Package definition for contiro_control (ament_python; also pip-installable)."""

from setuptools import find_packages, setup

package_name = 'contiro_control'

data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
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
    description='ADO-RITSMC controller (with FNTSMC baseline), tension allocation and the controller node',
    license='Apache-2.0',
    entry_points={'console_scripts': ['controller_node = contiro_control.controller_node:main']},
)
