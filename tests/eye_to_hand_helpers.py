"""The camera fixed in the cell that the eye-to-hand tests share: on a post beside the robot (0.62 m from
its axis, where the forearm sweeps), 1.1 m from the work area's centre, looking at it."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from cellctl.config import DEFAULT_CONFIG, load_config
from cellctl.formats import PoseSet, write_pose_set
from cellctl.geometry import look_at, matrix_to_quat
from cellctl.planning.views import make_coarse_pose_set

POST_EYE = np.array([0.47, -0.4, 1.4])
WORK_AREA = np.array([1.47, 0.0, 1.1])


def post_nominal() -> dict[str, list[float]]:
    """The post camera's nominal_camera_in_base as a config writes it: at POST_EYE, looking at WORK_AREA."""
    rotation = look_at(POST_EYE, WORK_AREA, up=(0.0, 0.0, 1.0))[:3, :3]
    return {"pos_m": POST_EYE.tolist(), "quat_wxyz": [float(q) for q in matrix_to_quat(rotation)]}


def fixed_camera_config(tmp_path: Path, coarse_picks: Sequence[int] | None = None) -> Path:
    """tmp_path/cell.yaml: the default cell with the post camera ("post", single frames) as its only camera
    and its sessions in tmp_path/sessions. The coarse scan's pose set: the shipped one, or (coarse_picks)
    those of the 4 x 4 coarse poses 1.1 m from the work area, written to tmp_path/coarse.yaml (the fixed
    camera captures once whatever the robot does)."""
    raw = yaml.safe_load(DEFAULT_CONFIG.read_text())
    camera = {"name": "post", "mount": "eye_to_hand", "nominal_camera_in_base": post_nominal(), "frames_averaged": 1}
    raw["cameras"] = [camera]
    raw["sessions"] = {"dir": str(tmp_path / "sessions")}
    coarse = DEFAULT_CONFIG.parent / "poses" / "coarse.yaml"  # absolute: the config is written elsewhere
    if coarse_picks is not None:
        camera_in_tcp = np.asarray(load_config().cameras[0].nominal_camera_in_tcp.matrix)
        poses = make_coarse_pose_set(camera_in_tcp, tuple(WORK_AREA), distance_m=1.1)
        names = tuple(poses.names[i] for i in coarse_picks)
        coarse = tmp_path / "coarse.yaml"
        write_pose_set(coarse, PoseSet(names, tuple(poses.tcp_in_base[i] for i in coarse_picks), "tool0"))
    raw["scan"]["coarse_poses"] = str(coarse)
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path
