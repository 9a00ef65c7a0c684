"""The starved-machine context: CPU pinning inherited by children, busy loops started and reaped."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from contiro_bringup.starve import parse_cpus, starved


def test_parse_cpus() -> None:
    first = min(os.sched_getaffinity(0))
    assert parse_cpus(str(first)) == {first}
    assert parse_cpus(f'{first}-{first}') == {first}
    for bad in ('', ',', '-1', '3-1', '99999'):
        with pytest.raises(ValueError):
            parse_cpus(bad)


def test_children_inherit_the_pinning_and_it_is_restored() -> None:
    original = os.sched_getaffinity(0)
    first = min(original)
    with starved(cpus={first}):
        child = subprocess.run(
            [sys.executable, '-c', 'import os; print(sorted(os.sched_getaffinity(0)))'],
            capture_output=True,
            text=True,
            check=True,
        )
    assert child.stdout.strip() == f'[{first}]'
    assert os.sched_getaffinity(0) == original


def test_busy_loops_spin_and_are_killed() -> None:
    with starved(busy_loops=2) as pids:
        assert len(pids) == 2
        time.sleep(0.5)
        ticks = []
        for pid in pids:
            with open(f'/proc/{pid}/stat') as stat:
                fields = stat.read().rsplit(')', 1)[1].split()
            ticks.append(int(fields[11]) + int(fields[12]))
        assert all(t > 0 for t in ticks), ticks  # they really use CPU
    time.sleep(0.2)
    for pid in pids:
        state = ''
        try:
            with open(f'/proc/{pid}/stat') as stat:
                state = stat.read().rsplit(')', 1)[1].split()[0]
        except FileNotFoundError:
            continue
        assert state in ('Z', 'X'), f'busy loop {pid} still in state {state}'


def test_negative_busy_loops_refused() -> None:
    with pytest.raises(ValueError), starved(busy_loops=-1):
        pass


@pytest.mark.parametrize('own_session', [True, False])
def test_busy_loops_session(own_session: bool) -> None:
    with starved(busy_loops=1, own_session=own_session) as pids:
        same = os.getsid(pids[0]) == os.getsid(0)
    assert same is not own_session
