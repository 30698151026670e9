"""Geometry against analytic cases and scipy.spatial.transform as an independent oracle."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from ahrsref import geometry as g

RNG = np.random.default_rng(42)


def random_quats(n: int) -> np.ndarray:
    return g.quat_normalize(RNG.normal(size=(n, 4)))


def to_scipy(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q_wxyz)[..., [1, 2, 3, 0]])


@pytest.mark.parametrize(
    ("euler_deg", "v_b", "v_n"),
    [
        ((90, 0, 0), (1, 0, 0), (0, 1, 0)),  # yaw 90: nose points east
        ((0, 90, 0), (1, 0, 0), (0, 0, -1)),  # pitch 90: nose points up (-down)
        ((0, 0, 90), (0, 1, 0), (0, 0, 1)),  # roll 90: right wing points down
    ],
)
def test_90_degrees_about_each_axis(euler_deg, v_b, v_n):
    y, p, r = np.radians(euler_deg)
    q = g.quat_from_euler_zyx(y, p, r)
    np.testing.assert_allclose(g.quat_rotate(q, v_b), v_n, atol=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(q) @ np.array(v_b, float), v_n, atol=1e-12)


def test_euler_is_zyx_composition():
    y, p, r = RNG.uniform(-3, 3, 100), RNG.uniform(-1.5, 1.5, 100), RNG.uniform(-3, 3, 100)
    z = np.zeros(100)
    composed = g.quat_multiply(g.quat_from_euler_zyx(y, z, z),
                               g.quat_multiply(g.quat_from_euler_zyx(z, p, z), g.quat_from_euler_zyx(z, z, r)))
    np.testing.assert_allclose(g.quat_normalize(composed), g.quat_from_euler_zyx(y, p, r), atol=1e-12)
    back = g.quat_to_euler_zyx(g.quat_from_euler_zyx(y, p, r))
    np.testing.assert_allclose(back, np.stack([y, p, r], axis=1), atol=1e-9)


def test_against_scipy():
    q1, q2 = random_quats(500), random_quats(500)
    r1, r2 = to_scipy(q1), to_scipy(q2)
    np.testing.assert_allclose(g.quat_to_matrix(q1), r1.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(g.quat_multiply(q1, q2)), (r1 * r2).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(g.quat_conjugate(q1)), r1.inv().as_matrix(), atol=1e-12)
    ypr = g.quat_to_euler_zyx(q1)
    np.testing.assert_allclose(ypr, r1.as_euler("ZYX"), atol=1e-9)
    np.testing.assert_allclose(g.quat_to_rotvec(q1), r1.as_rotvec(), atol=1e-9)
    rv = RNG.normal(size=(500, 3))
    np.testing.assert_allclose(g.quat_to_matrix(g.quat_from_rotvec(rv)),
                               Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(g.matrix_to_quat(r1.as_matrix()), q1, atol=1e-12)
    v = RNG.normal(size=(500, 3))
    np.testing.assert_allclose(g.quat_rotate(q1, v), r1.apply(v), atol=1e-12)


def test_slerp_against_scipy():
    q = random_quats(6)
    t = np.arange(6.0)
    tn = np.linspace(0, 5, 41)
    ours = g.quat_interp(t, q, tn)
    ref = Slerp(t, to_scipy(q))(tn)
    np.testing.assert_allclose(g.quat_to_matrix(ours), ref.as_matrix(), atol=1e-10)
    assert np.isnan(g.quat_interp(t, q, np.array([-1.0, 6.5]))).all()


def test_round_trips_and_unit_norm():
    q = random_quats(1000)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(g.matrix_to_quat(g.quat_to_matrix(q)), q, atol=1e-12)
    np.testing.assert_allclose(g.quat_from_rotvec(g.quat_to_rotvec(q)), q, atol=1e-12)
    # tiny angles stay accurate
    small = np.array([[1e-10, -2e-10, 3e-10]])
    np.testing.assert_allclose(g.quat_to_rotvec(g.quat_from_rotvec(small)), small, rtol=1e-9)


def test_frames():
    # east in ENU is y in NED; up is -down
    np.testing.assert_allclose(g.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_allclose(g.ned_to_enu(g.enu_to_ned([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(g.quat_to_matrix(g.Q_NED_ENU_WXYZ), g.R_NED_ENU, atol=1e-15)
    np.testing.assert_allclose(g.flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    # converting an attitude is the same as converting what it rotates into
    q_enu = random_quats(50)
    v_b = RNG.normal(size=(50, 3))
    np.testing.assert_allclose(g.quat_rotate(g.attitude_enu_to_ned(q_enu), v_b),
                               g.enu_to_ned(g.quat_rotate(q_enu, v_b)), atol=1e-12)
    np.testing.assert_allclose(g.attitude_ned_to_enu(g.attitude_enu_to_ned(q_enu)), q_enu, atol=1e-12)
    q_n_flu = random_quats(50)
    np.testing.assert_allclose(g.quat_rotate(g.attitude_flu_to_frd(q_n_flu), g.flu_to_frd(v_b)),
                               g.quat_rotate(q_n_flu, v_b), atol=1e-12)
    # heading: a level body facing north in NED faces north (+y) in ENU
    q_ned = g.quat_from_euler_zyx(0.0, 0.0, 0.0)
    nose_enu = g.quat_rotate(g.attitude_ned_to_enu(q_ned), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(nose_enu, [0.0, 1.0, 0.0], atol=1e-12)


def test_wrap_and_angle():
    np.testing.assert_allclose(g.wrap_angle_deg([181.0, -181.0, 180.0, -180.0, 540.0]),
                               [-179.0, 179.0, 180.0, 180.0, 180.0])
    q = g.quat_from_rotvec([[0.0, 0.0, np.radians(30)]])
    np.testing.assert_allclose(np.degrees(g.quat_angle(q)), [30.0])


def test_integrate_body_rate_constant_rate():
    omega = np.tile([0.0, 0.0, 0.1], (100, 1))
    q = g.integrate_body_rate([1, 0, 0, 0], omega, 0.01)
    np.testing.assert_allclose(np.degrees(g.quat_to_euler_zyx(q[-1])[0]), np.degrees(0.1), atol=1e-9)


def test_triad_recovers_the_attitude_with_declination():
    from ahrsref.geometry import quat_from_euler_zyx, quat_to_matrix, triad

    r_nb = quat_to_matrix(quat_from_euler_zyx(2.5, 0.3, -0.7))
    m_n = np.array([20.0, 0.0, 40.0])
    down_b = r_nb.T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(triad(down_b, r_nb.T @ m_n, 0.0), r_nb, atol=1e-12)
    # declination: magnetic north 10 deg east of true north
    rz = quat_to_matrix(quat_from_euler_zyx(np.radians(10.0), 0.0, 0.0))
    np.testing.assert_allclose(triad(down_b, r_nb.T @ (rz @ m_n), np.radians(10.0)), r_nb, atol=1e-12)
    # batched: the same for every row, and a field along down still gives a rotation
    many = triad(np.tile(down_b, (4, 1)), np.tile(r_nb.T @ m_n, (4, 1)), 0.0)
    np.testing.assert_allclose(many, np.broadcast_to(r_nb, (4, 3, 3)), atol=1e-12)
    r_degenerate = triad(down_b, down_b * 40.0, 0.0)
    np.testing.assert_allclose(r_degenerate @ r_degenerate.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r_degenerate @ down_b, [0.0, 0.0, 1.0], atol=1e-12)


def test_skew_is_the_cross_product():
    from ahrsref.geometry import skew

    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(a), b), np.cross(a, b), atol=1e-14)


def test_running_product_equals_repeated_multiplication():
    from ahrsref.geometry import quat_from_rotvec, quat_multiply, quat_running_product

    rng = np.random.default_rng(5)
    steps = quat_from_rotvec(rng.normal(scale=0.3, size=(50, 3)))
    out = quat_running_product(steps)
    ref = np.array([1.0, 0.0, 0.0, 0.0])
    assert out.shape == (51, 4)
    for i in range(50):
        ref = quat_multiply(ref, steps[i])
        np.testing.assert_allclose(out[i + 1], ref, atol=1e-12)


def test_slerp_small_angles_and_sign():
    """The sinc form of slerp at tiny and zero angles, and the short way round for -q1."""
    from ahrsref.geometry import quat_from_rotvec, quat_multiply, quat_slerp, quat_to_rotvec

    rng = np.random.default_rng(8)
    q0 = quat_from_rotvec(rng.normal(size=(20, 3)))
    for angle in (0.0, 1e-12, 1e-6, 0.3, 3.0):
        axis = rng.normal(size=(20, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        q1 = quat_multiply(q0, quat_from_rotvec(axis * angle))
        for q1s in (q1, -q1):  # the same rotation either sign
            mid = quat_slerp(q0, q1s, 0.25)
            step = quat_to_rotvec(quat_multiply(np.concatenate([q0[:, :1], -q0[:, 1:]], axis=1), mid))
            np.testing.assert_allclose(step, axis * angle * 0.25, atol=1e-12)


def test_dictionary_columns_leave_out_floats():
    import pandas as pd

    from ahrsref.datasets.run import dictionary_columns

    df = pd.DataFrame({"t": [0.0, 1.0], "flag": [True, False], "n": [1, 2], "name": ["a", "b"],
                       "x": np.array([1.0, 2.0], dtype=np.float32)})
    assert dictionary_columns(df.columns, df.dtypes) == ["flag", "n", "name"]
