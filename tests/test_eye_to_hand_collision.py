"""A camera fixed in the cell (eye_to_hand) is in the collision model from its config alone: its body
about its nominal_camera_in_base and the post (cameras[].post_size_m) from the floor up to it, so that
a motion and a scan pose through them are refused; post_size_m null leaves the body only; a size that
cannot be is one line naming the field. No twins."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml
from eye_to_hand_helpers import POST_EYE, WORK_AREA, post_nominal

from cellctl.config import DEFAULT_CONFIG, load_config
from cellctl.errors import ConfigError
from cellctl.planning.collision import CAMERA_BODY_M, CollisionModel
from cellctl.planning.views import make_coarse_pose_set, plan_coarse_views


def config_with(tmp_path: Path, **camera: object) -> object:
    raw = yaml.safe_load(DEFAULT_CONFIG.read_text())
    nominal = post_nominal()
    raw["cameras"].append({"name": "fixed", "mount": "eye_to_hand", "nominal_camera_in_base": nominal, **camera})
    raw["scan"]["coarse_poses"] = str(DEFAULT_CONFIG.parent / "poses" / "coarse.yaml")
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(raw))
    return load_config(path)


def _box(model: CollisionModel, name: str) -> tuple[np.ndarray, np.ndarray]:
    box = next(b for b in model.boxes if b.name == name)
    return box.box_in_base[:3, 3], box.half_size_m


def test_the_post_and_the_body_stand_where_the_config_puts_the_camera(tmp_path):
    config = config_with(tmp_path)
    model = CollisionModel.from_config(config)
    centre, half = _box(model, "fixed_body")
    assert np.allclose(centre, POST_EYE) and np.allclose(half, CAMERA_BODY_M / 2)
    centre, half = _box(model, "fixed_post")
    bottom, top = centre[2] - half[2], centre[2] + half[2]
    assert np.allclose(centre[:2], POST_EYE[:2]) and np.allclose(half[:2], 0.06)  # the default 0.12 x 0.12 m
    assert bottom == pytest.approx(0.0) and POST_EYE[2] - 0.11 < top < POST_EYE[2] - CAMERA_BODY_M / 2  # up to the body
    wide = CollisionModel.from_config(config_with(tmp_path, post_size_m=[0.3, 0.2]))
    assert np.allclose(_box(wide, "fixed_post")[1][:2], [0.15, 0.1])
    hung = CollisionModel.from_config(config_with(tmp_path, post_size_m=None))
    assert [b.name for b in hung.boxes if b.name.startswith("fixed")] == ["fixed_body"]


def test_a_motion_and_a_scan_pose_through_the_post_are_refused(tmp_path):
    config = config_with(tmp_path)
    model = CollisionModel.from_config(config)
    without = CollisionModel.from_config(
        dataclasses.replace(config, cameras=config.cameras[:1])  # the cell as it was without the fixed camera
    )
    home = np.radians(config.robot.home_joints_deg)
    swing = home.copy()
    swing[0] = np.radians(-60.0)  # joint 1 swings the arm towards the post's side
    assert without.check_motion(home, swing, config.spray.clearance_m).ok
    check = model.check_motion(home, swing, config.spray.clearance_m)
    assert not check.ok and check.min_clearance_m < 0 and check.obstacle in ("fixed_body", "fixed_post")

    camera_in_tcp = np.asarray(config.cameras[0].nominal_camera_in_tcp.matrix)
    poses = make_coarse_pose_set(camera_in_tcp, tuple(WORK_AREA), distance_m=1.1)
    before = plan_coarse_views(poses, without, config.spray.clearance_m, start_joints=home)
    after = plan_coarse_views(poses, model, config.spray.clearance_m, start_joints=home)
    assert all(view.ok for view in before)
    refused = [view for view in after if not view.ok]
    assert refused and all("fixed_post" in v.problem or "fixed_body" in v.problem for v in refused), refused
    assert len(refused) < len(after)  # the poses on the far side are still taken


def test_a_post_size_that_cannot_be_is_one_line(tmp_path):
    with pytest.raises(
        ConfigError, match=r"cell\.yaml: cameras\[1\]\.post_size_m\[0\] must be > 0 and <= 40 m, got 0.0"
    ):
        config_with(tmp_path, post_size_m=[0.0, 0.1])
