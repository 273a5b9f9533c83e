"""The controller's joints recorded with a capture (pose.json / poses.json "joints_deg", optional)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cellctl import kinematics
from cellctl.errors import FormatError
from cellctl.formats import (
    CameraModel,
    Capture,
    CapturePose,
    TargetSpec,
    read_calibration_dataset,
    read_capture,
    read_capture_pose,
    write_calibration_dataset,
    write_capture,
)

CAMERA = CameraModel(64, 48, 57.5, 57.5, 32.0, 24.0, (0.0,) * 5, 4000.0, "z", serial="SIM1")
JOINTS = np.radians([12.5, -20.0, 35.0, 170.0, -40.0, -150.0])  # a flipped wrist: the pose alone cannot say


def test_pose_json_keeps_the_joints_and_the_branch_they_name(tmp_path):
    tcp = kinematics.fk(JOINTS)
    depth = np.full((48, 64), 1.0, np.float32)
    write_capture(tmp_path / "c000", Capture("c000", depth, CAMERA, None, CapturePose("cam0", tcp, JOINTS)))
    back = read_capture(tmp_path / "c000").pose
    assert back is not None and back.joints_rad is not None
    assert np.allclose(back.joints_rad, JOINTS, atol=1e-7)
    assert np.allclose(kinematics.fk(back.joints_rad), back.tcp_in_base, atol=1e-6)
    # the branch nearest the ready posture is another one: the recorded joints are not recoverable from the pose
    assert not np.allclose(kinematics.ik_nearest(tcp, kinematics.READY_JOINTS_RAD), JOINTS, atol=1e-3)
    write_capture(tmp_path / "c001", Capture("c001", depth, CAMERA, None, CapturePose("cam0", tcp)))
    assert "joints_deg" not in json.loads((tmp_path / "c001" / "pose.json").read_text())
    assert read_capture_pose(tmp_path / "c001" / "pose.json").joints_rad is None


def test_calibration_dataset_keeps_the_joints_where_given(tmp_path):
    target = TargetSpec("checkerboard", 0.03, inner_corners=(7, 5))
    image = np.zeros((48, 64), np.uint8)
    views = [("pose_00.png", image, kinematics.fk(JOINTS)), ("pose_01.png", image, kinematics.fk(JOINTS * 0.5))]
    write_calibration_dataset(tmp_path / "ds", "eye_in_hand", CAMERA, target, views, [JOINTS, None])
    dataset = read_calibration_dataset(tmp_path / "ds")
    assert dataset.views[0].joints_rad is not None and np.allclose(dataset.views[0].joints_rad, JOINTS, atol=1e-7)
    assert dataset.views[1].joints_rad is None


def test_joints_that_are_not_six_numbers_are_one_line_naming_the_field(tmp_path):
    path = tmp_path / "pose.json"
    tcp = {"pos_mm": [1000.0, 0.0, 1200.0], "quat_wxyz": [1.0, 0.0, 0.0, 0.0]}
    path.write_text(json.dumps({"camera": "cam0", "tcp": tcp, "joints_deg": [0, 0, 0, 0, 0]}))
    with pytest.raises(FormatError, match=r"pose\.json: field 'joints_deg' must be 6 finite numbers"):
        read_capture_pose(path)


def test_the_hand_eye_robot_model_takes_the_recorded_joints_and_refuses_joints_of_another_pose():
    from cellctl.calibration.robot_error import RobotKinematics

    other = JOINTS * 0.5
    tcp = np.array([kinematics.fk(JOINTS), kinematics.fk(other)])
    guessed = RobotKinematics(tcp)  # no joints: the branch nearest the ready posture, another one for JOINTS
    assert not np.allclose(guessed.joints[0], JOINTS, atol=1e-3)
    recorded = RobotKinematics(tcp, joints=[JOINTS, None])
    assert np.allclose(recorded.joints[0], JOINTS) and np.allclose(recorded.joints[1], guessed.joints[1])
    # the two branches put a real arm's flange apart: the model must know which one the arm was in
    error = kinematics.KinematicError((0.0,) * 6, (0.0, 0.0, 0.0, 0.3e-3, 0.3e-3, 0.0))
    apart = np.linalg.norm(error.true_flange(JOINTS)[:3, 3] - error.true_flange(guessed.joints[0])[:3, 3])
    assert apart > 5e-5
    with pytest.raises(ValueError, match=r"view 1: the joints put the flange .* mm .* from the reported tcp"):
        RobotKinematics(tcp, joints=[JOINTS, JOINTS])
