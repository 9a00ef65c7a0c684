"""contiro_bringup.closed_loop's acceptance bounds: the integration test and the closed-loop
bench judge runs by the same numbers, chosen by the mock's plant."""

from __future__ import annotations

import pytest

from contiro_bringup.closed_loop import acceptance_bounds
from contiro_model.rig import read_ros_params_yaml
from contiro_ros_common.process import config_dir


def test_the_chain_allows_its_flexible_deflection_on_the_tip_only() -> None:
    chain, cc = acceptance_bounds('mujoco'), acceptance_bounds('cc')
    assert chain.bending_rmse_m == cc.bending_rmse_m == 0.010
    assert chain.tip_rmse_m == 0.015 and cc.tip_rmse_m == 0.010
    assert chain.peak_vibration_g == cc.peak_vibration_g == 2.0


def test_the_default_follows_the_configured_plant() -> None:
    physics = read_ros_params_yaml(config_dir() / 'mock_hardware.yaml')['physics']
    assert acceptance_bounds() == acceptance_bounds(physics)
    with pytest.raises(ValueError, match='physics'):
        acceptance_bounds('ode')
