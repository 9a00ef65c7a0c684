"""The live view (contiro_bringup.live_view, viewer_node): what the scene shows, checked against
the kinematics it draws, and the running server read as a Foxglove client reads it (WebSocket
protocol, protobuf SceneUpdate decoded from the schema the server advertises, JSON signals)."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from contiro_bringup.live_view import (
    BACKBONE_POINTS,
    LiveScene,
    ObstacleView,
    disk_quaternions,
    uncertainty_ellipsoid,
)
from contiro_model import kinematics
from contiro_model.rig import load_rig

RIG = load_rig()


def _xyz(point: object) -> np.ndarray:
    return np.array([point.x, point.y, point.z])  # type: ignore[attr-defined]


@given(
    ux=st.floats(-1.5, 1.5),
    uy=st.floats(-1.5, 1.5),
    fraction=st.floats(0.0, 1.0),
)
@settings(max_examples=60, deadline=None)
def test_disk_frames_are_the_backbone_frames(ux: float, uy: float, fraction: float) -> None:
    """A disk's orientation is the constant-curvature frame at its arc fraction: at f the arm is
    the arc of bending f u (paper eq. (1)), so its frame is tip_rotation(f u)."""
    u = np.array([ux, uy])
    (q,) = disk_quaternions(u, np.array([fraction]))
    np.testing.assert_allclose(
        Rotation.from_quat(q).as_matrix(),
        kinematics.tip_rotation(fraction * u, RIG.arm_length_m),
        atol=1e-9,
    )


def test_the_arm_is_drawn_where_the_kinematics_put_it() -> None:
    scene = LiveScene(RIG)
    assert scene.arm_entity(0) is None, 'nothing before the first state'
    u = np.array([0.4, -0.25])
    scene.set_bending(u)
    built = scene.arm_entity(123)
    assert built is not None
    arm = decoded(built)
    assert arm.timestamp.nanos == 123 and arm.id == 'arm' and arm.frame_id == 'world'
    (line,) = arm.lines
    points = np.array([_xyz(p) for p in line.points])
    assert len(points) == BACKBONE_POINTS
    np.testing.assert_allclose(points[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(points[-1], kinematics.tip_position(u, RIG.arm_length_m))
    assert len(arm.cylinders) == RIG.disk_count
    last = arm.cylinders[-1]
    np.testing.assert_allclose(_xyz(last.pose.position), points[-1], atol=1e-12)
    assert last.size.x == pytest.approx(RIG.disk_diameter_m)


def test_bad_inputs_are_not_drawn() -> None:
    scene = LiveScene(RIG)
    scene.set_bending(np.array([math.nan, 0.0]))
    scene.set_plan(np.array([[0.0, 0.0, math.inf], [0.0, 0.0, 0.5]]))
    scene.add_task_tip(np.array([0.0, math.nan, 0.5]))
    scene.set_obstacle(ObstacleView('x', np.array([0.1, 0.0, math.nan]), 0.02, np.eye(3) * 1e-6))
    scene.set_signal('solve_time_s', math.nan)
    assert list(decoded(scene.scene(0)).entities) == [] and scene.signals == {}
    with pytest.raises(ValueError, match='uncertainty_sigmas'):
        LiveScene(RIG, uncertainty_sigmas=-1.0)


@given(
    sigmas_m=st.lists(st.floats(1e-4, 0.05), min_size=3, max_size=3),
    rotation=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    k=st.floats(0.5, 5.0),
)
@settings(max_examples=60, deadline=None)
def test_uncertainty_ellipsoid_follows_the_covariance(
    sigmas_m: list[float], rotation: list[float], k: float
) -> None:
    """For a covariance R diag(s^2) R^T the ellipsoid has diameters 2 (r + k s_i) along R's
    axes: each drawn axis, scaled, maps back onto the covariance."""
    basis = Rotation.from_rotvec(rotation).as_matrix()
    covariance = basis @ np.diag(np.square(sigmas_m)) @ basis.T
    radius = 0.025
    size, q = uncertainty_ellipsoid(covariance, radius, k)
    axes = Rotation.from_quat(q).as_matrix()
    assert np.linalg.det(axes) == pytest.approx(1.0)
    for i in range(3):
        sigma = (0.5 * size[i] - radius) / k
        variance = float(axes[:, i] @ covariance @ axes[:, i])
        assert sigma == pytest.approx(math.sqrt(variance), rel=1e-6, abs=1e-9)
    assert sorted(size) == pytest.approx(sorted(2 * (radius + k * np.array(sigmas_m))))


def test_the_scene_holds_every_part_once_it_is_known() -> None:
    scene = LiveScene(RIG)
    scene.set_bending(np.array([0.2, 0.1]))
    position = np.array([0.1, 0.0, 0.55])
    scene.set_obstacle(ObstacleView('slider_0', position, 0.025, np.eye(3) * 1e-6))
    scene.set_plan(np.array([[0.0, 0.0, 0.6], [0.01, 0.0, 0.6], [0.02, 0.0, 0.59]]))
    for x in (0.0, 0.01, 0.02):
        scene.add_task_tip(np.array([x, 0.0, 0.6]))
    ids = [e.id for e in decoded(scene.scene(5)).entities]
    assert ids == ['arm', 'obstacle/slider_0', 'plan', 'task']
    obstacle = decoded(scene.obstacle_entities(5)[0])
    solid, ellipsoid = obstacle.spheres
    assert solid.size.x == pytest.approx(0.05)
    assert ellipsoid.size.x == pytest.approx(2 * (0.025 + 3 * 1e-3))


def test_the_frame_tree_is_sent_with_the_tip_where_the_kinematics_put_it() -> None:
    scene = LiveScene(RIG)
    before = decoded(scene.frame_transforms(7)).transforms
    assert [(t.parent_frame_id, t.child_frame_id) for t in before] == [
        ('world', 'base_link'),
        ('tip', 'tip_imu'),
        ('tip', 'tip_sonar'),
    ], 'no tip transform before the first arm state'
    u = np.array([0.3, -0.2])
    scene.set_bending(u)
    transforms = decoded(scene.frame_transforms(7)).transforms
    tip = transforms[-1]
    assert (tip.parent_frame_id, tip.child_frame_id) == ('base_link', 'tip')
    assert (tip.timestamp.seconds, tip.timestamp.nanos) == (0, 7)
    position = kinematics.tip_position(u, RIG.arm_length_m)
    assert np.allclose([tip.translation.x, tip.translation.y, tip.translation.z], position)
    q = [tip.rotation.x, tip.rotation.y, tip.rotation.z, tip.rotation.w]
    expected = kinematics.tip_rotation(u, RIG.arm_length_m)
    assert np.allclose(Rotation.from_quat(q).as_matrix(), expected, atol=1e-9)


# ---------------------------------------------------------------------- the running viewer
def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return int(probe.getsockname()[1])


def _message_class(schema_name: str, descriptor_set: bytes):  # type: ignore[no-untyped-def]
    """The protobuf class of ``schema_name`` built from a FileDescriptorSet, as a Foxglove
    client builds it from the schema a channel advertises."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file
    pool = descriptor_pool.DescriptorPool()
    added: set[str] = set()
    while len(added) < len(files):  # each file after the files it imports
        ready = [f for f in files if f.name not in added and set(f.dependency) <= added]
        assert ready, 'the schema imports a file it does not carry'
        for file in ready:
            pool.Add(file)
            added.add(file.name)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def decoded(message):  # type: ignore[no-untyped-def]
    """A foxglove-sdk message (opaque) as the protobuf message a client receives."""
    schema = type(message).get_schema()
    return _message_class(schema.name, bytes(schema.data)).FromString(message.encode())


async def _read_view(port: int, seconds: float) -> tuple[dict, list, list, list]:
    """``(channels by topic, scene messages, signal dicts, frame transforms)`` read for
    ``seconds``."""
    import websockets

    url = f'ws://127.0.0.1:{port}'
    # the subprotocols a Foxglove client offers; foxglove-sdk 0.30 answers with the newer one
    offered = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
    async with websockets.connect(url, subprotocols=offered) as ws:  # type: ignore[arg-type]
        assert ws.subprotocol in offered, ws.subprotocol
        channels: dict[str, dict] = {}
        deadline = time.monotonic() + 20.0
        while not {'/contiro/scene', '/contiro/signals', '/tf'} <= set(channels):
            assert time.monotonic() < deadline, f'channels advertised: {sorted(channels)}'
            message = json.loads(await asyncio.wait_for(ws.recv(), 20.0))
            if message['op'] == 'advertise':
                channels.update({c['topic']: c for c in message['channels']})
        scene_id, signals_id, frames_id = 1, 2, 3
        await ws.send(
            json.dumps(
                {
                    'op': 'subscribe',
                    'subscriptions': [
                        {'id': scene_id, 'channelId': channels['/contiro/scene']['id']},
                        {'id': signals_id, 'channelId': channels['/contiro/signals']['id']},
                        {'id': frames_id, 'channelId': channels['/tf']['id']},
                    ],
                }
            )
        )
        scene = channels['/contiro/scene']
        scene_class = _message_class(scene['schemaName'], base64.b64decode(scene['schema']))
        tf = channels['/tf']
        frames_class = _message_class(tf['schemaName'], base64.b64decode(tf['schema']))
        scenes, signals, frames = [], [], []
        stop = time.monotonic() + seconds
        while time.monotonic() < stop:
            data = await asyncio.wait_for(ws.recv(), 5.0)
            if not isinstance(data, bytes):
                continue
            opcode, subscription, _log_time_ns = struct.unpack_from('<BIQ', data)
            payload = data[13:]
            if opcode != 1:
                continue
            if subscription == scene_id:
                scenes.append(scene_class.FromString(payload))
            elif subscription == signals_id:
                signals.append(json.loads(payload))
            elif subscription == frames_id:
                frames.append(frames_class.FromString(payload))
        return channels, scenes, signals, frames


@pytest.mark.ros
@pytest.mark.slow
def test_the_viewer_serves_the_running_graph_to_a_foxglove_client(tmp_path: Path) -> None:
    """The sim graph with ``--view``: a client on the Foxglove WebSocket protocol gets the arm,
    both obstacles with their uncertainty, the plan and the task path, and finite signals."""
    from contiro_bringup.demo import port_overrides
    from contiro_bringup.launcher import GraphRunner, load_graph

    port = _free_port()
    graph = load_graph('sim').with_viewer(port)
    runner = GraphRunner(
        graph,
        tmp_path / 'logs',
        overrides=port_overrides([n.name for n in graph.nodes], tmp_path / 'dev'),
    )
    try:
        runner.start()
        runner.wait_ready(timeout_s=90.0)
        time.sleep(6.0)  # the task starts and plans come
        channels, scenes, signals, frames = asyncio.run(_read_view(port, 3.0))
        runner.check_alive()
    finally:
        codes = runner.stop()
    assert codes['viewer'] == 0, runner.processes['viewer'].output()[-3000:]
    assert channels['/contiro/scene']['schemaName'] == 'foxglove.SceneUpdate'
    assert channels['/contiro/signals']['encoding'] == 'json'
    assert len(scenes) >= 20, f'{len(scenes)} scenes in 3 s at 20 Hz'
    last = {entity.id: entity for entity in scenes[-1].entities}
    assert set(last) == {'arm', 'obstacle/static_0', 'obstacle/slider_0', 'plan', 'task'}, last
    arm = last['arm']
    assert len(arm.lines[0].points) == BACKBONE_POINTS and len(arm.cylinders) == RIG.disk_count
    tip = arm.lines[0].points[-1]
    assert 0.3 < tip.z <= RIG.arm_length_m + 1e-9, tip
    for name in ('obstacle/static_0', 'obstacle/slider_0'):
        solid, ellipsoid = last[name].spheres
        assert ellipsoid.size.x >= solid.size.x > 0.0
    assert len(last['plan'].lines[0].points) >= 2
    keys = set().union(*signals)
    assert {'bending_error_rad', 'solve_time_s', 'tip_lateral_accel_g', 'true_clearance_m'} <= keys
    assert all(math.isfinite(v) for s in signals for v in s.values())
    assert channels['/tf']['schemaName'] == 'foxglove.FrameTransforms'
    assert len(frames) >= 20, f'{len(frames)} frame trees in 3 s at 20 Hz'
    children = [t.child_frame_id for t in frames[-1].transforms]
    assert children == ['base_link', 'tip_imu', 'tip_sonar', 'tip'], children
    tip_frame = frames[-1].transforms[3].translation
    assert 0.3 < tip_frame.z <= RIG.arm_length_m + 1e-9, tip_frame
