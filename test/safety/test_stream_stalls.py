"""Case 11 of issue 13: a test that depends on a live stream fails, never skips, when the
stream stalls; a test that needs a quiet machine says so in its name and still runs in CI.

Checked statically over every test file: no test skips at run time (``pytest.skip(...)`` in a body,
``skipif`` on an environment variable or the machine's load), none is ``xfail``, and a test
that looks at the machine's load (``os.getloadavg``, /proc/loadavg) has ``quiet`` in its
name. And for this suite's own harness: waiting on a stream that stalls raises
AssertionError (a failure), not a skip.
"""

from __future__ import annotations

import ast
import math
import threading
from pathlib import Path

import pytest

from contiro_bringup.faults import GraphSession

TEST_ROOT = Path(__file__).resolve().parents[1]
LOAD_WORDS = ('getloadavg', 'loadavg')


def _test_files() -> list[Path]:
    return sorted(
        path for path in TEST_ROOT.rglob('*.py') if path.resolve() != Path(__file__).resolve()
    )


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Attribute):
        return f'{_dotted(node.value)}.{node.attr}'
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Call):
        return _dotted(node.func)
    return ''


def runtime_skips(source: str, name: str) -> list[str]:
    """Where ``source`` skips or xfails a test on a run-time condition."""
    found = []
    for node in ast.walk(ast.parse(source, name)):
        if not isinstance(node, ast.Call):
            continue
        called = _dotted(node.func)
        where = f'{name}:{node.lineno}'
        if called in ('pytest.skip', 'skip'):
            found.append(f'{where}: pytest.skip() at run time')
        elif called.endswith('mark.skipif') or called.endswith('mark.xfail'):
            found.append(f'{where}: {called.rsplit(".", 1)[-1]}({ast.unparse(node)[:120]})')
        elif called == 'pytest.xfail':
            found.append(f'{where}: pytest.xfail() at run time')
    return found


def unnamed_quiet_tests(source: str, name: str) -> list[str]:
    """Test functions that look at the machine's load without ``quiet`` in their name."""
    found = []
    for node in ast.walk(ast.parse(source, name)):
        if isinstance(node, ast.FunctionDef) and node.name.startswith('test_'):
            body = ast.unparse(node)
            if any(word in body for word in LOAD_WORDS) and 'quiet' not in node.name:
                found.append(f'{name}:{node.lineno}: {node.name} reads the load, name lacks quiet')
    return found


def test_the_scanner_finds_what_it_must() -> None:
    """The checks below cannot pass by finding nothing: they catch each form."""
    sample = """
import os, pytest
def test_a():
    if not messages:
        pytest.skip('no messages: machine too slow')
@pytest.mark.skipif(os.environ.get('CI') == '1', reason='flaky under load')
def test_b(): pass
@pytest.mark.xfail(reason='stalls')
def test_c(): pass
def test_d():
    assert os.getloadavg()[0] < 1.0
def test_quiet_machine_timing():
    assert os.getloadavg()[0] < 1.0
"""
    assert len(runtime_skips(sample, 'sample')) == 3
    assert unnamed_quiet_tests(sample, 'sample') == [
        'sample:10: test_d reads the load, name lacks quiet'
    ]


def test_no_test_skips_on_a_stall_or_a_loaded_machine() -> None:
    found = [
        hit
        for path in _test_files()
        for hit in runtime_skips(path.read_text(), str(path.relative_to(TEST_ROOT)))
    ]
    print('\n[safety] run-time skips found:\n' + ('\n'.join(found) or 'none'))
    assert not found, 'tests that skip instead of failing:\n' + '\n'.join(found)


def test_a_test_needing_a_quiet_machine_says_so() -> None:
    found = [
        hit
        for path in _test_files()
        for hit in unnamed_quiet_tests(path.read_text(), str(path.relative_to(TEST_ROOT)))
    ]
    assert not found, '\n'.join(found)


class _Silent:
    """A recording that never receives anything (a stalled stream)."""

    lock = threading.Lock()

    def snapshot(self) -> tuple[list, list]:
        return [], []


class _Alive:
    def check_alive(self) -> None:
        return None


def test_waiting_on_a_stalled_stream_fails_not_skips(tmp_path: Path) -> None:
    session = GraphSession(tmp_path, echo=lambda _line: None)
    session.runner = _Alive()  # type: ignore[assignment]
    session.recordings = {'/arm/state': _Silent(), '/servo/command': _Silent()}
    with pytest.raises(AssertionError, match=r"\['/arm/state', '/servo/command'\]"):
        session.wait_streaming(['/arm/state', '/servo/command'], timeout_s=0.3)
    assert session.wait_for('/arm/state', timeout_s=0.2) is None  # callers assert on it
    session.recordings['/mock/min_clearance'] = _Silent()
    assert math.isnan(session.min_clearance_m())  # no data is not a clearance: > 0 fails on it
