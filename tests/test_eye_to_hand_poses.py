"""`cellctl calibrate poses` for a camera fixed in the cell (eye_to_hand), no twins: the mode comes from
the config camera's mount (or --mount); every pose holds the board on the flange (nominal_target_in_tcp)
whole in the fixed camera's view, about --radius from it, and the recipe's joint moves to it from home
keep the spray clearance from the cell (the camera's post included); bad input is one line."""

from __future__ import annotations

import numpy as np
from eye_to_hand_helpers import fixed_camera_config

from cellctl.cli import main
from cellctl.config import load_config
from cellctl.formats import TargetSpec, read_pose_set
from cellctl.geometry import apply_transform, invert_transform


def test_the_poses_show_the_flange_board_to_the_fixed_camera_clear_of_the_cell(tmp_path):
    from cellctl import kinematics
    from cellctl.calibration.poses import board_outline
    from cellctl.planning.collision import CollisionModel
    from cellctl.planning.views import DEFAULT_CAMERA

    config_path = fixed_camera_config(tmp_path)
    out = tmp_path / "poses.yaml"
    assert main(["calibrate", "poses", "--pose-set", str(out), "--config", str(config_path), "--n", "6"]) == 0
    config = load_config(config_path)
    camera = config.camera("post")
    camera_in_base = camera.nominal_camera_in_base.matrix
    outline = board_outline(TargetSpec("checkerboard", 0.065, inner_corners=(11, 8)))  # the command's default
    model = CollisionModel.from_config(config)
    joints = np.radians(config.robot.home_joints_deg)
    pose_set = read_pose_set(out)
    assert len(pose_set) == 6 and "eye-to-hand" in out.read_text().splitlines()[0]
    for tcp in pose_set.tcp_in_base:
        board_in_camera = invert_transform(camera_in_base) @ tcp @ camera.nominal_target_in_tcp.matrix
        assert 0.9 - 0.05 < np.linalg.norm(board_in_camera[:3, 3]) < 1.1 + 0.05  # --radius 1.0 (+-10 %, aimed off)
        local = apply_transform(board_in_camera, outline)
        u = DEFAULT_CAMERA.fx * local[:, 0] / local[:, 2] + DEFAULT_CAMERA.cx
        v = DEFAULT_CAMERA.fy * local[:, 1] / local[:, 2] + DEFAULT_CAMERA.cy
        assert np.all(local[:, 2] > 0.5)
        assert np.all((u > 0) & (u < DEFAULT_CAMERA.width) & (v > 0) & (v < DEFAULT_CAMERA.height))
        following = kinematics.ik_nearest(tcp, joints)
        assert following is not None
        assert model.check_motion(joints, following).min_clearance_m >= config.spray.clearance_m
        joints = following


def test_an_eye_to_hand_mode_without_a_fixed_camera_or_with_a_stand_centre_is_one_line(tmp_path, capsys):
    out = tmp_path / "poses.yaml"
    config_path = str(fixed_camera_config(tmp_path))
    cases = [
        (["--mount", "eye_to_hand"], "camera cam0 of the default cell (no --config) has no nominal_camera_in_base"),
        (["--config", config_path, "--target-centre", "1.4", "0", "1"], "camera post is eye_to_hand"),
        (["--config", config_path, "--camera", "nope"], "no camera named 'nope' (post)"),
        (["--config", config_path, "--mount", "eye_in_hand"], f"camera post of {config_path} is eye_to_hand (fixed"),
    ]
    for extra, message in cases:
        assert main(["calibrate", "poses", "--pose-set", str(out), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("cellctl calibrate: ") and message in err, err
    assert not out.exists()
