"""Synthetic HC-SR04-like obstacle measurement streams shared by the perception tests."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

SPEED_M_S = 0.3
RAIL_DIR = np.array([1.0, 0.0, 0.0])
START_M = np.array([-0.15, 0.25, 0.3])
NOISE_HALF_WIDTH_M = 0.003  # paper Sec. 3.1: HC-SR04 accuracy +-3 mm
PERIOD_S = 1.0 / 16.0
JITTER_S = 0.005
DROPOUT_P = 0.05
INITIAL_VELOCITY_ERROR_M_S = -0.02  # paper Fig. 10


@dataclass(frozen=True)
class Stream:
    t_s: FloatArray
    z_m: FloatArray

    @staticmethod
    def truth(t_s: FloatArray) -> FloatArray:
        out: FloatArray = START_M[None, :] + SPEED_M_S * t_s[:, None] * RAIL_DIR[None, :]
        return out


def make_stream(seed: int, duration_s: float, *, noise: bool = True) -> Stream:
    """~16 Hz (62.5 ms +- 5 ms), uniform +-3 mm noise per axis, 5 % dropouts, one 0.4 s gap."""
    rng = np.random.default_rng(seed)
    n = int(duration_s / PERIOD_S) + 2
    t = np.arange(n) * PERIOD_S + rng.uniform(-JITTER_S, JITTER_S, n)
    t[0] = 0.0
    keep = rng.uniform(size=n) > DROPOUT_P
    keep[0] = True
    b0 = rng.uniform(1.0, max(1.0, duration_s - 1.5))
    keep &= ~((t > b0) & (t < b0 + 0.4))
    keep &= t <= duration_s
    t = t[keep]
    z = Stream.truth(t)
    if noise:
        z = z + rng.uniform(-NOISE_HALF_WIDTH_M, NOISE_HALF_WIDTH_M, (t.size, 3))
    return Stream(t_s=t, z_m=z)


@pytest.fixture
def stream_factory() -> Callable[..., Stream]:
    return make_stream


@pytest.fixture
def initial_velocity() -> FloatArray:
    out: FloatArray = (SPEED_M_S + INITIAL_VELOCITY_ERROR_M_S) * RAIL_DIR
    return out
