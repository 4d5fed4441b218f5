import numpy as np
import pinocchio as pin
import pytest

from hopper_rt.core.model import HopperModel
from hopper_rt.core.urdf import to_urdf


def thesis_jacobian_transpose(qh, qk, lu, ll):
    """Thesis eq. 3.1 (rows hip, rail, knee), reordered to q = (rail, hip, knee)."""
    return np.array([
        [0.0, 1.0],
        [lu * np.cos(qh) + ll * np.cos(qh + qk), lu * np.sin(qh) + ll * np.sin(qh + qk)],
        [ll * np.cos(qh + qk), ll * np.sin(qh + qk)],
    ])


def test_foot_jacobian_matches_thesis_closed_form(ghent, rng):
    m = HopperModel(ghent.robot)
    for _ in range(20):
        q = np.array([rng.uniform(0.2, 2.0), rng.uniform(-0.5, 1.5), rng.uniform(-2.8, 0.3)])
        JT = m.jacobian_foot_world(q).T
        np.testing.assert_allclose(JT, thesis_jacobian_transpose(q[1], q[2], 0.45, 0.45),
                                   atol=1e-12)


def test_foot_position_convention_and_hip_height(ghent, rng):
    m = HopperModel(ghent.robot)
    lu = ll = 0.45
    for _ in range(20):
        qh, qk = rng.uniform(-0.5, 1.5), rng.uniform(-2.8, 0.3)
        q = np.array([1.0, qh, qk])
        expected = [lu * np.sin(qh) + ll * np.sin(qh + qk),
                    -(lu * np.cos(qh) + ll * np.cos(qh + qk))]
        np.testing.assert_allclose(m.foot_position_in_hip(q), expected, atol=1e-12)
        # thesis eq. 3.2: hip height above the foot
        assert m.hip_height_from_foot(q) == pytest.approx(lu * np.cos(qh) + ll * np.cos(qh + qk))
    q = m.neutral(0.7)
    assert m.foot_position_in_hip(q)[0] == pytest.approx(0.0, abs=1e-12)  # foot under hip
    assert m.foot_position_world(q)[1] == pytest.approx(0.0, abs=1e-12)  # ... on the ground


def test_jacobian_matches_finite_differences(ghent, rng):
    m = HopperModel(ghent.robot)
    q = np.array([0.8, 0.4, -0.9])
    J = m.jacobian_foot_world(q)
    eps = 1e-7
    for k in range(3):
        dq = np.zeros(3)
        dq[k] = eps
        fd = (m.foot_position_world(q + dq) - m.foot_position_world(q - dq)) / (2 * eps)
        np.testing.assert_allclose(J[:, k], fd, atol=1e-7)


def test_mass_matrix_properties_and_armature(ghent, rng):
    m = HopperModel(ghent.robot)
    bare = HopperModel(ghent.robot, inertial_effects=False)
    q = np.array([0.8, 0.4, -0.9])
    M = m.mass_matrix(q)
    np.testing.assert_allclose(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    np.testing.assert_allclose(M - bare.mass_matrix(q), np.diag([0.0, 0.43, 0.43]), atol=1e-12)
    assert M[0, 0] == pytest.approx(13.2)  # everything rides on the rail
    # gravity on the rail row is the total weight
    assert m.gravity_force(q)[0] == pytest.approx(13.2 * 9.81)


def test_urdf_export_loads_in_pinocchio_with_same_dynamics(ghent, tmp_path, rng):
    path = tmp_path / "ghent.urdf"
    path.write_text(to_urdf(ghent.robot))
    pm = pin.buildModelFromUrdf(str(path))
    pm.gravity.linear = np.array([0.0, -9.81, 0.0])  # URDF carries no gravity; ours is -y
    pd = pm.createData()
    assert [pm.names[i] for i in range(1, pm.njoints)] == ["rail", "hip", "knee"]
    bare = HopperModel(ghent.robot, inertial_effects=False)
    for _ in range(5):
        q = np.array([rng.uniform(0.3, 1.5), rng.uniform(-0.5, 1.5), rng.uniform(-2.5, 0.3)])
        v = rng.normal(size=3)
        np.testing.assert_allclose(pin.crba(pm, pd, q), bare.mass_matrix(q), atol=1e-12)
        np.testing.assert_allclose(pin.nonLinearEffects(pm, pd, q, v), bare.bias(q, v),
                                   atol=1e-10)
    assert 'damping="5"' in path.read_text()


def test_per_tick_float_terms_match_the_array_methods(ghent):
    m = HopperModel(ghent.robot)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = np.array([rng.uniform(0.3, 1.0), rng.uniform(-0.5, 1.2), rng.uniform(-2.2, 0.1)])
        v = rng.normal(size=3)
        m.mass_matrix_inverse(q + 0.1)  # leave other placements in pin.Data
        foot_x, foot_y, jx, jy, com_y, vcom_y = m.leg_terms(q, v)
        np.testing.assert_allclose((foot_x, foot_y), m.foot_position_in_hip(q), atol=1e-14)
        np.testing.assert_allclose([jx, jy], m.jacobian_foot_world(q), atol=1e-14)
        com, vcom = m.com_height_rate(q, v)
        assert com_y == pytest.approx(com - q[0], abs=1e-14)
        assert vcom_y == pytest.approx(vcom, abs=1e-14)
        mi, h, jx, jy, gx, gy = m.pinned_foot_terms(q, v)
        np.testing.assert_allclose(mi, m.mass_matrix_inverse(q), atol=1e-12)
        np.testing.assert_allclose(h, m.bias(q, v), atol=1e-12)
        np.testing.assert_allclose([jx, jy], m.jacobian_foot_world(q), atol=1e-14)
        np.testing.assert_allclose((gx, gy), m.foot_drift_world(q, v), atol=1e-12)
