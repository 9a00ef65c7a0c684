"""Compile every node's numba kernels into the on-disk cache, once, before anything runs.

    .venv/bin/python -m contiro_bringup.warmup

On a fresh machine (or a fresh clone: the cache lives in ``__pycache__`` next to the sources)
the first start of each compute node compiles its kernels, 3-10 s per node. A graph started
then spends its first seconds compiling while its ports and topics are already up, and a test
that replays a bag into a node at once loses the first samples. This builds the controller,
observer and replanner nodes with their shipped parameter files, exactly as they start (each
loads or compiles its kernels in its constructor), and the mock's plant, then stops. With the
cache filled it takes a few seconds. The test command and the demo run it first.
"""

from __future__ import annotations

import os
import sys
import time

import rclpy

from contiro_ros_common.process import config_dir, reserve_domain_id


def main() -> int:
    started = time.monotonic()
    # The nodes are built, not spun, but each still joins DDS: on loopback, in a domain of its
    # own unless the caller chose one.
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    reservation = None
    if 'ROS_DOMAIN_ID' not in os.environ:
        reservation = reserve_domain_id()
        os.environ['ROS_DOMAIN_ID'] = str(reservation.domain_id)
    from contiro_control.controller_node import ControllerNode
    from contiro_mock_hardware.mujoco_plant import MujocoPlant
    from contiro_mock_hardware.plant import Plant, PlantConfig
    from contiro_model.rig import load_rig
    from contiro_perception.observer_node import ObserverNode
    from contiro_planner.replanner_node import ReplannerNode

    plant_config = PlantConfig(load_rig())
    Plant(plant_config, seed=0)  # compiles (or loads) the plant's kernels
    MujocoPlant(plant_config, seed=0)
    for name, factory in (
        ('controller', ControllerNode),
        ('observer', ObserverNode),
        ('replanner', ReplannerNode),
    ):
        params = [str(config_dir() / 'rig.yaml'), str(config_dir() / f'{name}.yaml')]
        args = ['--ros-args']
        for path in params:
            args += ['--params-file', path]
        args += ['-r', f'__node:={name}']
        rclpy.init(args=args)
        try:
            factory().destroy_node()
        finally:
            rclpy.shutdown()
    if reservation is not None:
        reservation.release()
    print(f'[contiro] kernels compiled or loaded in {time.monotonic() - started:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
