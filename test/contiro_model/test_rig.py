"""Rig parameters load from config/rig.yaml, carry the paper's values, and refuse bad input."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from contiro_model.rig import RIG_FIELD_SPECS, RigParameters, load_rig, rig_from_mapping

REPO = Path(__file__).resolve().parents[2]


def test_rig_yaml_has_every_field_and_the_paper_values() -> None:
    rig = load_rig(REPO / 'config' / 'rig.yaml')
    assert rig.arm_length_m == 0.6
    assert rig.disk_count == 12
    assert rig.disk_diameter_m == 0.03
    assert rig.spring_axial_stiffness_n_per_m == 50.0
    assert rig.max_bending_rad == pytest.approx(math.pi / 2)
    assert rig.servo_torque_limit_nm == 6.0
    assert math.degrees(rig.servo_resolution_rad) == pytest.approx(0.088, abs=1e-3)
    assert rig.servo_response_time_s <= 0.010
    assert (rig.sonar_min_range_m, rig.sonar_max_range_m) == (0.02, 4.0)
    assert rig.control_rate_hz == 100.0
    assert (rig.mpc_horizon_steps, rig.mpc_step_s) == (10, 0.05)
    assert (rig.ritsmc_sliding_gain, rig.ado_observer_gain) == (5.0, 10.0)
    assert rig.static_obstacle_diameter_m == 0.05
    assert rig.slider_max_speed_m_s == 0.5
    spans = [hi - lo for lo, hi in zip(rig.workspace_min_m, rig.workspace_max_m, strict=True)]
    assert spans == pytest.approx([0.5, 0.5, 0.6])
    angles = [math.degrees(a) for a in rig.cable_angles_rad]
    assert angles == pytest.approx([0.0, 90.0, 180.0, 270.0])


def test_every_yaml_float_is_written_as_a_float() -> None:
    """ROS types a parameter by its YAML literal: `1` would load as an integer."""
    document = yaml.safe_load((REPO / 'config' / 'rig.yaml').read_text())
    values = document['/**']['ros__parameters']['rig']
    for spec in RIG_FIELD_SPECS:
        value = values[spec.name]
        items = value if isinstance(value, list) else [value]
        want = spec.item_kind if spec.kind is tuple else spec.kind
        assert all(type(item) is want for item in items), f'rig.{spec.name}: {value!r}'


def _values() -> dict[str, object]:
    return load_rig(REPO / 'config' / 'rig.yaml').to_mapping()


def test_round_trip_through_a_mapping() -> None:
    rig = rig_from_mapping({f'rig.{k}': v for k, v in _values().items()})
    assert rig == load_rig(REPO / 'config' / 'rig.yaml')


@pytest.mark.parametrize(
    ('key', 'value', 'words'),
    [
        ('arm_length_m', -0.6, 'rig.arm_length_m'),
        ('arm_length_m', float('nan'), 'finite'),
        ('disk_count', 12.5, 'integer'),
        ('payload_kg', 7.0, 'rig.payload_kg'),
        ('cable_angles_rad', [0.0, 1.0], '4 entries'),
        ('servo_ids', [1, 1, 2, 3], 'distinct'),
        ('max_bending_rad', 4.0, 'allowed range'),
    ],
)
def test_bad_values_name_the_key(key: str, value: object, words: str) -> None:
    values = _values()
    values[key] = value
    with pytest.raises(ValueError, match=words):
        rig_from_mapping(values)


def test_missing_key_is_named() -> None:
    values = _values()
    del values['pulley_radius_m']
    with pytest.raises(ValueError, match='rig.pulley_radius_m'):
        rig_from_mapping(values)


def test_bad_file_names_the_file(tmp_path: Path) -> None:
    text = (
        (REPO / 'config' / 'rig.yaml').read_text().replace('arm_length_m: 0.6', 'arm_length_m: 9.0')
    )
    path = tmp_path / 'rig.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=r'rig\.yaml: .*rig.arm_length_m'):
        load_rig(path)


def test_derived_quantities() -> None:
    rig: RigParameters = load_rig(REPO / 'config' / 'rig.yaml')
    assert rig.cable_max_tension_n == pytest.approx(rig.servo_torque_limit_nm / rig.pulley_radius_m)
    assert rig.control_period_s == pytest.approx(0.01)
    assert rig.encoder_counts_per_rev == 4096
