"""A camera fixed in the cell (eye_to_hand) through the real drivers and the daemon's steps: the
calibrate step calibrates it with the board held by the flange (camera_in_base against the simulated
cell's truth, and away from its nominal place), and the coarse scan georeferences its grid points into
the base frame from that camera_in_base, whatever the robot's pose (against the true crossings). Kept lean:
the one fixed camera (the flange camera's path is covered by test_demo and test_recipe_calibrate), the
fewest poses the step takes (6), a ChArUco board (no optics measured), single frames. The camera twin
runs in a user + network namespace of its own (drivers/camera/netns.py)."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from eye_to_hand_helpers import fixed_camera_config

from cellctl.cell import steps
from cellctl.cell.daemon import Devices
from cellctl.cell.devices import prepare_session
from cellctl.cell.params import CalibrateParams, ScanParams, TargetParams
from cellctl.cell.recipe import load_recipes
from cellctl.cell.runner import Gate, StepContext
from cellctl.cell.session import SessionStore
from cellctl.cell.simcell import SimScene, SimulatedCell, true_camera_in_base
from cellctl.config import load_config
from cellctl.formats import read_calibration_dataset, read_capture_pose
from cellctl.geometry import transform_difference
from cellctl.reconstruction.georeference import CameraMount, read_camera_mount
from drivers.camera.netns import namespaces_available, run_in_namespace

REPO = Path(__file__).resolve().parents[1]
ADDRESS = "127.0.0.2"  # the twin, in the test's own network namespace

pytestmark = pytest.mark.slow

# the simulator's A1 ChArUco board (drivers.sim.scenes.CHARUCO_A1)
CHARUCO = TargetParams("charuco", 0.065, None, (12, 9), 0.048, "DICT_6X6_250")


def context(cell: SimulatedCell, config_path: Path, recipe: int) -> tuple[StepContext, Devices]:
    config = load_config(config_path, cell.start())
    devices = cell.connect_devices(config)
    store = SessionStore(Path(config.sessions.dir))
    session = store.create(load_recipes()[recipe], config)
    ctx = StepContext(config, Gate(), devices.robot, session, cameras=devices.cameras, store=store)
    ctx.data.update(prepare_session(config, store)(session, devices))
    return ctx, devices


def scenario(tmp_path: Path) -> dict[str, Any]:
    """Calibrate the fixed camera on the board scene, then coarse-scan the mesh with the cell's calibration;
    returns the figures the test checks (run in a namespace with 127.0.0.2)."""
    config_path = fixed_camera_config(tmp_path, coarse_picks=(5, 6))  # two coarse poses
    config = load_config(config_path)
    cell = SimulatedCell(config, SimScene("charuco"), camera_address=ADDRESS)
    try:
        ctx, devices = context(cell, config_path, 3)
        start = np.asarray(ctx.robot.joints(), float)
        steps.calibrate(ctx, CalibrateParams(count=6, target=CHARUCO))  # (a ChArUco board: no optics measured)
        devices.close()
    finally:
        cell.close()
    assert ctx.store is not None
    stored = {name: json.loads((ctx.store.calibration_dir / f"{name}.json").read_text()) for name in ("post",)}
    datasets = ctx.session.folder / "calibration_datasets"
    figures: dict[str, Any] = {
        "mounts": {name: data["mount"] for name, data in stored.items()},
        "keys": {name: sorted(k for k in data if k.startswith("camera_in")) for name, data in stored.items()},
        "dataset_mount": json.loads((datasets / "post" / "poses.json").read_text())["mount"],
        "calibration_error": transform_difference(
            np.array(stored["post"]["camera_in_base"]), true_camera_in_base(config.camera("post"))
        ),
        "moves_min_clearance_m": _moves_min_clearance(config, start, read_calibration_dataset(datasets / "post").views),
        "nominal_error": transform_difference(
            config.camera("post").nominal_camera_in_base.matrix, true_camera_in_base(config.camera("post"))
        ),
    }
    # the scan: the cell's calibration (what the calibrate step left) georeferences the fixed camera
    cell = SimulatedCell(config, SimScene(), camera_address=ADDRESS)
    try:
        ctx, devices = context(cell, config_path, 1)
        steps.coarse_scan(ctx, ScanParams(frames_averaged=1))
        devices.close()
        truth = cell.scene.truth()["grid_points_m"]
    finally:
        cell.close()
    folder = ctx.session.folder
    by_camera: dict[str, list[Path]] = {}
    for path in sorted((folder / "captures" / "coarse").iterdir()):
        by_camera.setdefault(json.loads((path / "pose.json").read_text())["camera"], []).append(path)
    figures["captures"] = {name: len(paths) for name, paths in by_camera.items()}
    figures["scan"] = {}
    nominal = CameraMount("eye_to_hand", config.camera("post").nominal_camera_in_base.matrix)
    for name, paths in by_camera.items():
        mount = read_camera_mount(folder / "calibration" / f"{name}.json")
        figures["scan"][name] = {"mount": mount.mount, **_against_truth(ctx, paths, mount, truth)}
    figures["scan_nominal_post"] = _against_truth(ctx, by_camera["post"], nominal, truth)
    return figures


def _moves_min_clearance(config: Any, start: np.ndarray, views: Any) -> float:
    """The smallest clearance along the step's joint moves from start through its poses (move_to_tcp:
    the nearest inverse kinematics solution to each view's reported pose), in the cell's collision model
    (the post included)."""
    from cellctl import kinematics
    from cellctl.planning.collision import CollisionModel

    model = CollisionModel.from_config(config)
    joints, smallest = start, np.inf
    for view in views:
        following = kinematics.ik_nearest(view.tcp_in_base, joints)
        smallest = min(smallest, model.check_motion(joints, following).min_clearance_m)
        joints = following
    return float(smallest)


def _against_truth(ctx: StepContext, paths: list[Path], mount: CameraMount, truth: np.ndarray) -> dict[str, Any]:
    """The scan step's grid points of these captures georeferenced by mount, against the nearest true
    crossing: how many, their median distance (single frames at 1.1 m: mostly ToF noise) and their
    mean offset (what a wrong mount shows as)."""
    offsets = []
    for path in paths:
        points = ctx.data["points"][("coarse", path.name)].points_m  # what the scan step extracted
        base = mount.georeference(points, read_capture_pose(path / "pose.json").tcp_in_base)
        nearest = np.argmin(np.linalg.norm(base[:, None] - truth[None], axis=2), axis=1)
        offsets.append(base - truth[nearest])
    offset = np.concatenate(offsets)
    return {
        "points": len(offset),
        "median_m": float(np.median(np.linalg.norm(offset, axis=1))),
        "bias_m": float(np.linalg.norm(offset.mean(axis=0))),
    }


@pytest.mark.skipif(not namespaces_available(), reason="no user + network namespaces (unshare -rn)")
def test_a_fixed_camera_calibrates_and_scans_into_the_base_frame(tmp_path):
    out = tmp_path / "figures.json"
    done = run_in_namespace([sys.executable, __file__, str(tmp_path), str(out)], [ADDRESS], REPO)
    assert done.returncode == 0, done.stderr[-3000:]
    figures = json.loads(out.read_text())
    print(json.dumps(figures))
    assert figures["mounts"] == {"post": "eye_to_hand"}
    assert figures["keys"] == {"post": ["camera_in_base"]}
    assert figures["dataset_mount"] == "eye_to_hand"
    translation_m, rotation_rad = figures["calibration_error"]
    assert translation_m < 0.003 and rotation_rad < 0.005, figures["calibration_error"]
    assert figures["moves_min_clearance_m"] >= 0.05  # spray.clearance_m: the post, the floor (was -0.15 m, elbow)
    assert figures["nominal_error"][0] > 0.008  # the calibration found the post, not its nominal place
    assert figures["captures"] == {"post": 1}  # two coarse poses: the fixed camera captures once, where it stands
    scan = figures["scan"]["post"]
    assert scan["mount"] == "eye_to_hand"
    assert scan["points"] > 100 and scan["median_m"] < 0.01 and scan["bias_m"] < 0.006, scan
    assert figures["scan_nominal_post"]["bias_m"] > 0.012  # the post's nominal place would show (22 mm)


if __name__ == "__main__":  # the scenario, inside the namespace the test made
    logging.basicConfig(level=logging.WARNING)
    result = scenario(Path(sys.argv[1]))
    Path(sys.argv[2]).write_text(json.dumps(result))
