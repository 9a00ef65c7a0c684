"""Fast paths of the per-cycle obstacle handling against the plain checks they replace."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_planner.problem import ObstaclePrediction, _psd_symmetric
from contiro_planner.receding import cylinder_as_spheres


def _reference_checks(cov: np.ndarray) -> tuple[bool, bool]:
    """The checks ObstaclePrediction made before (np.allclose + eigvalsh)."""
    symmetric = bool(np.allclose(cov, cov.T, rtol=1e-9, atol=1e-15))
    psd = float(np.min(np.linalg.eigvalsh(cov))) >= -1e-12 * max(1.0, float(np.max(cov)))
    return symmetric, symmetric and psd


@st.composite
def _covariance(draw: st.DrawFn) -> np.ndarray:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(['diag', 'psd', 'indefinite', 'asym', 'zero', 'tiny_asym']))
    scale = draw(st.sampled_from([1e-8, 1e-4, 1.0]))
    if kind == 'diag':
        d = rng.uniform(-0.1 if draw(st.booleans()) else 0.0, 1.0, 3)
        return scale * np.diag(d)
    if kind == 'zero':
        return np.zeros((3, 3))
    a = rng.standard_normal((3, 3))
    if kind == 'psd':
        return scale * a @ a.T
    if kind == 'indefinite':
        return scale * (a + a.T)
    if kind == 'asym':
        return scale * a
    m = scale * a @ a.T
    m[0, 1] *= 1.0 + 1e-10  # inside the relative tolerance
    return m


@settings(max_examples=400, deadline=None)
@given(_covariance())
def test_psd_symmetric_matches_the_plain_checks(cov: np.ndarray) -> None:
    assert _psd_symmetric(cov) == _reference_checks(cov)


def test_psd_symmetric_edge_cases() -> None:
    assert _psd_symmetric(np.diag([1.0, 0.0, -1e-13])) == (True, True)
    assert _psd_symmetric(np.diag([1.0, 0.0, -1e-11])) == (True, False)
    off = np.eye(3)
    off[0, 1] = 1e-3
    assert _psd_symmetric(off) == (False, False)


def test_cylinder_spheres_equal_validated_construction() -> None:
    post = ObstaclePrediction(
        position_m=np.array([0.2, -0.1, 0.0]),
        velocity_m_s=np.array([0.01, 0.02, 0.03]),
        radius_m=0.025,
        stamp_s=1.5,
        position_cov_m2=np.diag([1e-6, 2e-6, 3e-6]),
        velocity_cov_m2_s2=1e-4 * np.eye(3),
        obstacle_id='static_0',
    )
    spheres = cylinder_as_spheres(post, 0.55, 0.6)
    for k, sphere in enumerate(spheres):
        checked = ObstaclePrediction(
            position_m=sphere.position_m,
            velocity_m_s=sphere.velocity_m_s,
            radius_m=sphere.radius_m,
            stamp_s=sphere.stamp_s,
            position_cov_m2=sphere.position_cov_m2,
            velocity_cov_m2_s2=sphere.velocity_cov_m2_s2,
            obstacle_id=sphere.obstacle_id,
        )
        assert sphere.obstacle_id == f'static_0#{k}'
        assert sphere.velocity_m_s[2] == 0.0
        for attr in ('position_m', 'velocity_m_s', 'position_cov_m2', 'velocity_cov_m2_s2'):
            np.testing.assert_array_equal(getattr(sphere, attr), getattr(checked, attr))
            assert not getattr(sphere, attr).flags.writeable
        assert (sphere.radius_m, sphere.stamp_s) == (checked.radius_m, checked.stamp_s)
        t = np.array([1.5, 2.0, 3.0])
        for a, b in zip(sphere.predict(t), checked.predict(t), strict=True):
            np.testing.assert_array_equal(a, b)
    # the source is untouched (the derived spheres own their position / velocity)
    np.testing.assert_array_equal(post.position_m, [0.2, -0.1, 0.0])
    np.testing.assert_array_equal(post.velocity_m_s, [0.01, 0.02, 0.03])


def test_validation_still_refuses_bad_covariances() -> None:
    asym = np.diag([1e-6, 1e-6, 1e-6])
    asym[0, 2] = 1e-7
    for cov in (asym, np.diag([1e-6, -1e-3, 1e-6])):
        with pytest.raises(ValueError):
            ObstaclePrediction(np.zeros(3), np.zeros(3), 0.02, position_cov_m2=cov)
