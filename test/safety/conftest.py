"""The whole-graph safety suite (issue 13): the eight processes of config/graphs/sim.yaml
against the mock, faults injected while the arm moves, each guarantee measured.

Each module shares ONE graph run (``session``, module scope) between the cases that do not
disturb each other, in file order; every case starts from a known state and ends with the
invariants every case shares (:meth:`GraphSession.assert_invariants`: no process died except
one killed on purpose, finite values, commands within limits, no contact). The module's graph
must stop with every node exiting 0 on SIGINT (checked at teardown).

Measured figures are printed as ``[safety figure] name = value unit (bound ...)`` lines (run
with ``-s`` to see them as they come) and listed again at the end of the session.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from contiro_bringup.faults import FIGURES, MOVING_O_PATH, GraphSession


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if FIGURES:
        terminalreporter.section('safety figures (measured)')
        for line in FIGURES:
            terminalreporter.write_line(line)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """A failed case on a running graph gets every node's thread stacks in its report: a node
    that stopped answering shows where it is stuck."""
    report = yield
    session = getattr(item, 'funcargs', {}).get('session')
    if report.when == 'call' and report.failed and isinstance(session, GraphSession):
        report.sections.append(('node stacks at the failure', session.dump_stacks()))
    return report


def start_session(
    tmp_path_factory: pytest.TempPathFactory,
    name: str,
    overrides: dict[str, dict[str, Any]],
    topics: tuple[str, ...] | None = None,
    graph_name: str = 'sim',
) -> GraphSession:
    merged = {k: dict(v) for k, v in MOVING_O_PATH.items()}
    for node, values in overrides.items():
        merged.setdefault(node, {}).update(values)
    work_dir = tmp_path_factory.mktemp(name)
    if topics is None:
        session = GraphSession(work_dir, graph_name, overrides=merged)
    else:
        session = GraphSession(work_dir, graph_name, overrides=merged, topics=topics)
    try:
        startup_s = session.start()
        # The arm is moving once the planner has blended onto the path (start delay 1 s +
        # blend 3 s); every stream the cases watch must be live before the first fault.
        streams = [
            '/arm/state',
            '/servo/command',
            '/planner/reference',
            '/tip/imu',
            '/tip/range',
            '/encoders/joint_states',
            '/servo/joint_states',
            '/obstacles/odom',
            '/mock/arm_state',
            '/controller/debug',
        ]
        session.wait_streaming([t for t in streams if t in session.recordings], timeout_s=60.0)
        session.sleep(4.0)
    except BaseException:
        codes = session.stop()
        print(f'graph did not come up (exit codes {codes})\n{session.logs()}')
        raise
    print(f'\n[safety] graph {session.graph_name} up in {startup_s:.1f} s ({name})')
    return session


@pytest.fixture(scope='module')
def session(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[GraphSession]:
    """The module's graph run: the module's ``GRAPH_NAME`` (default ``sim``), overrides from
    its ``GRAPH_OVERRIDES``, the topics recorded from its ``RECORDED_TOPICS`` (default: all)."""
    overrides = getattr(request.module, 'GRAPH_OVERRIDES', {})
    topics = getattr(request.module, 'RECORDED_TOPICS', None)
    graph_name = getattr(request.module, 'GRAPH_NAME', 'sim')
    name = request.module.__name__.rsplit('.', 1)[-1]
    running = start_session(tmp_path_factory, name, overrides, topics, graph_name)
    try:
        yield running
    finally:
        codes = running.stop()
    leftovers = [n for n, p in running.runner.processes.items() if p.is_running()]
    unclean = running.unclean_exits(codes)
    if unclean or leftovers:
        print(running.logs())
    assert not leftovers, f'processes left behind: {leftovers}'
    assert not unclean, f'unclean exit on SIGINT: {unclean} (all codes {codes})'


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # The cases on a running graph start real processes and take minutes; the static checks
    # of test_stream_stalls.py do neither.
    for item in items:
        uses_graph = 'session' in getattr(item, 'fixturenames', ())
        if Path(str(item.fspath)).parent.name == 'safety' and uses_graph:
            item.add_marker(pytest.mark.ros)
            item.add_marker(pytest.mark.slow)
