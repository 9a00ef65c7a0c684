"""The kernel warm-up builds the compute nodes once and exits cleanly."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.ros
def test_warmup_builds_the_nodes_and_exits_0() -> None:
    done = subprocess.run(
        [sys.executable, '-m', 'contiro_bringup.warmup'],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert 'kernels compiled or loaded' in done.stdout
    assert 'Traceback' not in done.stderr
