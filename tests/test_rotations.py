import numpy as np

from robot_model.rotations import (
    exp_so3,
    mat_to_quat,
    mat_to_rpy,
    quat_to_mat,
    quat_to_rpy,
    rot_x,
    rot_y,
    rot_z,
    rpy_to_mat,
    skew,
)


def test_rotations_quaternion_round_trip(rng):
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(mat_to_quat(quat_to_mat(q)), q, atol=1e-12)


def test_rotations_rpy_round_trip(rng):
    for _ in range(200):
        rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        np.testing.assert_allclose(mat_to_rpy(rpy_to_mat(*rpy)), rpy, atol=1e-12)


def test_rotations_skew_is_cross_product(rng):
    a, b = rng.normal(size=(2, 3))
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-15)


def test_rotations_elementary_axes_and_exp():
    np.testing.assert_allclose(rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rot_y(np.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(rot_x(np.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(exp_so3([0, 0, 0.3]), rot_z(0.3), atol=1e-15)


def test_rotations_quat_to_rpy_matches_matrix_path(rng):
    for _ in range(200):
        rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        np.testing.assert_allclose(quat_to_rpy(mat_to_quat(rpy_to_mat(*rpy))), rpy, atol=1e-9)
