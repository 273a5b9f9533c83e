"""Rigid transforms, quaternions and the ABB robtarget boundary."""

import numpy as np
import pytest

from cellctl.geometry import (
    apply_transform,
    invert_transform,
    is_rotation,
    look_at,
    make_transform,
    matrix_to_quat,
    matrix_to_rotvec,
    pose_from_robtarget,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
    robtarget_from_pose,
    rotation_angle,
    rotvec_to_matrix,
    transform_difference,
)

RNG = np.random.default_rng(7)


def random_quats(n: int) -> np.ndarray:
    quats = RNG.normal(size=(n, 4))
    return quats / np.linalg.norm(quats, axis=1, keepdims=True)


def test_quaternion_matrix_round_trip_over_many_random_rotations():
    for quat in random_quats(500):
        back = matrix_to_quat(quat_to_matrix(quat))
        assert np.allclose(back, quat * np.sign(quat[0]), atol=1e-12)


def test_round_trip_near_180_degrees_where_w_is_small():
    # Rotations of ~pi make w ~ 0: Shepperd's method must pick another pivot and stay exact.
    for axis in np.eye(3):
        rotation = rotvec_to_matrix(axis * (np.pi - 1e-9))
        assert np.allclose(quat_to_matrix(matrix_to_quat(rotation)), rotation, atol=1e-9)


def test_quat_multiply_composes_like_matrices():
    a, b = random_quats(2)
    assert np.allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)
    identity = quat_multiply(a, quat_conjugate(a))
    assert np.allclose(identity, [1, 0, 0, 0], atol=1e-12)


def test_hand_computed_quaternions():
    # 90 degrees about z: x -> y.
    quat = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]
    assert np.allclose(quat_to_matrix(quat) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # q and -q are the same rotation; the canonical form has w >= 0.
    assert np.allclose(quat_normalize([-1, 0, 0, 0]), [1, 0, 0, 0])
    with pytest.raises(ValueError, match="no direction"):
        quat_normalize([0, 0, 0, 0])


def test_transform_inverse_and_point_mapping():
    rotation = quat_to_matrix(random_quats(1)[0])
    transform = make_transform(rotation, [0.3, -0.2, 1.1])
    points = RNG.normal(size=(20, 3))
    mapped = apply_transform(transform, points)
    assert np.allclose(apply_transform(invert_transform(transform), mapped), points, atol=1e-12)
    assert np.allclose(invert_transform(transform) @ transform, np.eye(4), atol=1e-12)


def test_rotvec_round_trip_and_angle():
    for rotvec in RNG.normal(size=(200, 3)):
        rotvec *= min(1.0, 3.0 / np.linalg.norm(rotvec))
        rotation = rotvec_to_matrix(rotvec)
        assert is_rotation(rotation)
        assert np.allclose(matrix_to_rotvec(rotation), rotvec, atol=1e-9)
        assert rotation_angle(rotation) == pytest.approx(np.linalg.norm(rotvec), abs=1e-9)


def test_abb_robtarget_conversion_against_hand_computed_values():
    # tool0 of an IRB 4600-60/2.05 at zero joints: trans [1270, 0, 1570] mm, rot [0.70711, 0, 0.70711, 0]
    # is a 90 degree rotation about y: the flange's z axis points along the base's +x.
    pose = pose_from_robtarget([1270.0, 0.0, 1570.0], [0.70710678, 0.0, 0.70710678, 0.0])
    assert np.allclose(pose[:3, 3], [1.27, 0.0, 1.57])
    assert np.allclose(pose[:3, 2], [1.0, 0.0, 0.0], atol=1e-8)
    assert np.allclose(pose[:3, 0], [0.0, 0.0, -1.0], atol=1e-8)
    pos_mm, quat = robtarget_from_pose(pose)
    assert np.allclose(pos_mm, [1270.0, 0.0, 1570.0])
    assert np.allclose(quat, [0.70710678, 0.0, 0.70710678, 0.0], atol=1e-8)


def test_robtarget_round_trip_keeps_q1_non_negative():
    for quat in random_quats(100):
        pos_mm = RNG.uniform(-2000, 2000, 3)
        back_pos, back_quat = robtarget_from_pose(pose_from_robtarget(pos_mm, quat))
        assert np.allclose(back_pos, pos_mm, atol=1e-9)
        assert back_quat[0] >= 0
        assert np.allclose(back_quat, quat * np.sign(quat[0]), atol=1e-12)


def test_robtarget_with_wrong_lengths_is_rejected():
    with pytest.raises(ValueError, match="3 values"):
        pose_from_robtarget([1, 2], [1, 0, 0, 0])
    with pytest.raises(ValueError, match="4 values"):
        pose_from_robtarget([1, 2, 3], [1, 0, 0])


def test_look_at_points_the_optical_axis_at_the_target():
    camera_in_world = look_at([0.0, 0.0, 1.0], [1.0, 0.5, 0.2])
    assert is_rotation(camera_in_world[:3, :3])
    direction = np.array([1.0, 0.5, -0.8]) / np.linalg.norm([1.0, 0.5, -0.8])
    assert np.allclose(camera_in_world[:3, 2], direction)
    # OpenCV: y is down, so the camera's y axis has a negative world-z component.
    assert camera_in_world[2, 1] < 0


def test_transform_difference():
    a = make_transform(rotvec_to_matrix([0, 0, 0.01]), [0, 0, 0])
    b = make_transform(np.eye(3), [0.003, 0.004, 0])
    distance, angle = transform_difference(a, b)
    assert distance == pytest.approx(0.005)
    assert angle == pytest.approx(0.01, abs=1e-12)


def test_quaternion_norm_error_is_the_norm_only_when_it_is_off_one() -> None:
    from cellctl.geometry import quaternion_norm_error

    assert quaternion_norm_error([1.0, 0.0, 0.0, 0.0]) is None
    assert quaternion_norm_error([0.5, 0.5, 0.5, 0.5005]) is None  # norm 1.00025, within 1e-3
    assert quaternion_norm_error([0.5, 0.5, 0.5, 0.5005], tolerance=1e-4) == pytest.approx(1.00025, abs=1e-6)
    assert quaternion_norm_error([2.0, 0.0, 0.0, 0.0]) == 2.0
    norm = quaternion_norm_error([float("nan"), 0.0, 0.0, 0.0])
    assert norm is not None and norm != norm  # NaN is no unit quaternion
