"""`cellctl calibrate` on the example dataset (tests/data/calib_eye_in_hand) and on bad input.

Every user mistake must end in exit code 2 and one line that names the file and what is wrong,
never a traceback.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cellctl.cli import main
from cellctl.formats import read_pose_set
from cellctl.geometry import transform_difference

CONTRACT_KEYS = {
    "mount",
    "camera_in_tcp",
    "target_in_base",
    "method",
    "views_used",
    "rejected",
    "reprojection_rms_px",
    "sigma",
}


@pytest.fixture
def dataset(fixtures_dir, tmp_path) -> Path:
    """A private copy of the example dataset that a test may break."""
    copy = tmp_path / "calib"
    shutil.copytree(fixtures_dir / "calib_eye_in_hand", copy)
    return copy


def _truth(fixtures_dir) -> dict:
    return json.loads((fixtures_dir / "truth" / "calib_eye_in_hand.json").read_text())


def _fails_with(argv: list[str], capsys, *fragments: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("cellctl calibrate: "), last
    for fragment in fragments:
        assert fragment in last, last
    return last


def test_calibrate_writes_the_contract_and_lands_near_the_truth(fixtures_dir, tmp_path, capsys):
    out = tmp_path / "c.json"
    assert main(["calibrate", str(fixtures_dir / "calib_eye_in_hand"), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result) >= CONTRACT_KEYS
    assert result["mount"] == "eye_in_hand" and result["method"] == "tsai"
    assert result["views_used"] == 8 and result["rejected"] == []
    assert len(result["sigma"]["translation_m"]) == 3 and len(result["sigma"]["rotation_rad"]) == 3
    truth = _truth(fixtures_dir)
    translation, rotation = transform_difference(np.array(result["camera_in_tcp"]), np.array(truth["camera_in_tcp"]))
    # 8 poses only (the 0.5 mm / 0.5 mrad is for 20): allow twice that
    assert translation < 1e-3 and rotation < 1e-3
    target_t, _ = transform_difference(np.array(result["target_in_base"]), np.array(truth["target_in_base"]))
    assert target_t < 2e-3  # same target frame as the fixture's truth (origin at the black corner square)
    assert result["reprojection_rms_px"] < 0.3
    # per view: the pose the calibration predicts against the view's own PnP
    assert len(result["views"]) == 8
    assert result["pnp_difference"]["mean_position_mm"] < 1.0


def test_calibrate_prints_json_on_stdout_without_json_option(fixtures_dir, capsys):
    assert main(["calibrate", str(fixtures_dir / "calib_eye_in_hand"), "--method", "park", "--no-refine"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["method"] == "park" and result["refined"] is False


def test_a_view_without_the_target_is_reported_and_skipped(dataset, capsys, tmp_path):
    blank = np.full((480, 640), 40, np.uint8)
    import cv2

    cv2.imwrite(str(dataset / "pose_03.png"), blank)
    out = tmp_path / "c.json"
    assert main(["calibrate", str(dataset), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["views_used"] == 7
    assert [(r["image"], r["stage"]) for r in result["rejected"]] == [("pose_03.png", "detection")]
    assert "not found" in result["rejected"][0]["reason"]
    assert "rejected pose_03.png" in capsys.readouterr().err


def test_too_few_usable_views(dataset, capsys):
    import cv2

    for index in (0, 1, 2):
        cv2.imwrite(str(dataset / f"pose_{index:02d}.png"), np.full((480, 640), 40, np.uint8))
    _fails_with(["calibrate", str(dataset)], capsys, "only 5 usable views", "at least 6", "pose_00.png")


def test_missing_poses_json(dataset, capsys):
    (dataset / "poses.json").unlink()
    _fails_with(["calibrate", str(dataset)], capsys, "poses.json", "missing")


def test_malformed_poses_json(dataset, capsys):
    (dataset / "poses.json").write_text('{"mount": "eye_in_hand", "poses": [')
    _fails_with(["calibrate", str(dataset)], capsys, "poses.json", "not valid JSON")


def test_poses_json_with_a_wrong_image_name(dataset, capsys):
    poses = json.loads((dataset / "poses.json").read_text())
    poses["poses"][4]["image"] = "pose_99.png"
    (dataset / "poses.json").write_text(json.dumps(poses))
    _fails_with(["calibrate", str(dataset)], capsys, "poses[4].image", "pose_99.png")


def test_poses_json_with_a_bad_quaternion(dataset, capsys):
    poses = json.loads((dataset / "poses.json").read_text())
    poses["poses"][2]["tcp"]["quat_wxyz"] = [1.0, 1.0, 0.0, 0.0]
    (dataset / "poses.json").write_text(json.dumps(poses))
    _fails_with(["calibrate", str(dataset)], capsys, "poses[2].tcp.quat_wxyz", "unit quaternion")


def test_unknown_mount(dataset, capsys):
    poses = json.loads((dataset / "poses.json").read_text())
    poses["mount"] = "eye_on_hand"
    (dataset / "poses.json").write_text(json.dumps(poses))
    _fails_with(["calibrate", str(dataset)], capsys, "mount", "eye_on_hand")


def test_a_dataset_with_the_wrong_mount_is_refused(dataset, capsys):
    # the example dataset is eye-in-hand; read as eye-to-hand no single camera pose fits the views
    poses = json.loads((dataset / "poses.json").read_text())
    poses["mount"] = "eye_to_hand"
    (dataset / "poses.json").write_text(json.dumps(poses))
    _fails_with(["calibrate", str(dataset)], capsys, "do not fit one rigid eye_to_hand mount", "mount")


def test_tcp_positions_in_metres_instead_of_millimetres_are_refused(dataset, capsys):
    poses = json.loads((dataset / "poses.json").read_text())
    for pose in poses["poses"]:
        pose["tcp"]["pos_mm"] = [v / 1000 for v in pose["tcp"]["pos_mm"]]
    (dataset / "poses.json").write_text(json.dumps(poses))
    _fails_with(["calibrate", str(dataset)], capsys, "pos_mm must be millimetres")


def test_unknown_target_kind(dataset, capsys):
    (dataset / "target.json").write_text(json.dumps({"kind": "circles", "square_m": 0.065}))
    _fails_with(["calibrate", str(dataset)], capsys, "target.json", "circles")


def test_unknown_charuco_dictionary(dataset, capsys):
    target = {"kind": "charuco", "squares": [12, 9], "square_m": 0.065, "marker_m": 0.048, "dictionary": "DICT_9X9_1"}
    (dataset / "target.json").write_text(json.dumps(target))
    _fails_with(["calibrate", str(dataset)], capsys, "DICT_9X9_1")


def test_images_of_the_wrong_size(dataset, capsys):
    camera = json.loads((dataset / "camera.json").read_text())
    camera["width"], camera["height"] = 1280, 960
    (dataset / "camera.json").write_text(json.dumps(camera))
    _fails_with(["calibrate", str(dataset)], capsys, "pose_00.png", "1280x960")


def test_not_a_dataset(tmp_path, capsys):
    _fails_with(["calibrate", str(tmp_path / "nowhere")], capsys, "nowhere", "no such directory")


def test_compare_of_two_calibrations(fixtures_dir, tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["calibrate", str(fixtures_dir / "calib_eye_in_hand"), "--json", str(a)]) == 0
    assert main(["calibrate", str(fixtures_dir / "calib_eye_in_hand"), "--method", "daniilidis", "--json", str(b)]) == 0
    out = tmp_path / "cmp.json"
    assert main(["calibrate", "compare", str(a), str(b), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    # the same data through the same adjustment: the seeds differ, the optimum does not
    assert report["significant"] is False and report["delta_position_mm"] < 0.01
    assert "agree within 3 sigma" in capsys.readouterr().err


def test_compare_needs_two_calibration_files(tmp_path, capsys):
    _fails_with(["calibrate", "compare", str(tmp_path / "a.json")], capsys, "two calibration JSON files")
    (tmp_path / "x.json").write_text(json.dumps({"mount": "eye_in_hand"}))
    _fails_with(["calibrate", "compare", str(tmp_path / "x.json"), str(tmp_path / "x.json")], capsys, "camera_in_tcp")
    calibration = {"mount": "eye_in_hand", "camera_in_tcp": np.eye(4).tolist()}
    for sigma in (["x", 0.1, 0.1], [0.1, -1, 0.1], [0.1, 0.1]):
        (tmp_path / "s.json").write_text(json.dumps({**calibration, "sigma": {"translation_m": sigma}}))
        _fails_with(["calibrate", "compare", str(tmp_path / "s.json"), str(tmp_path / "s.json")], capsys, "sigma.")


def test_poses_subcommand_writes_a_pose_set(tmp_path, capsys):
    out = tmp_path / "poses.yaml"
    assert main(["calibrate", "poses", "--pose-set", str(out), "--n", "8", "--seed", "3"]) == 0
    pose_set = read_pose_set(out)
    assert len(pose_set) == 8
    _fails_with(["calibrate", "poses"], capsys, "--pose-set")


@pytest.mark.parametrize("config_args", [[], ["--config", "config/cell.yaml"]])
def test_poses_subcommand_moves_through_its_poses_clear_of_the_cell(tmp_path, config_args):
    """The calibrate recipe step joint-moves from home to each pose in turn (the nearest IK solution):
    no sample of those moves comes closer than the spray clearance to the cell or the robot itself."""
    from cellctl import kinematics
    from cellctl.config import load_config
    from cellctl.planning.collision import CollisionModel

    repo = Path(__file__).resolve().parents[1]
    config_args = [str(repo / a) if a.endswith(".yaml") else a for a in config_args]
    out = tmp_path / "poses.yaml"
    assert main(["calibrate", "poses", "--pose-set", str(out), *config_args]) == 0
    config = load_config()
    model = CollisionModel.from_config(config)
    joints = np.radians(config.robot.home_joints_deg)
    for tcp in read_pose_set(out).tcp_in_base:
        following = kinematics.ik_nearest(tcp, joints)
        assert following is not None and kinematics.within_limits(following, -kinematics.PLANNING_MARGIN_RAD)
        assert model.check_motion(joints, following).min_clearance_m >= config.spray.clearance_m
        joints = following


def test_the_cell_calibration_poses_are_reachable_and_see_the_whole_board():
    """config/poses/calibration.yaml: 20 poses, each reachable by the IRB 4600 and showing the
    default board (A1, 11 x 8 inner corners, centre 1.45 m ahead, 0.9 m up) whole to cam0."""
    from cellctl.calibration.poses import board_outline
    from cellctl.calibration.refine import project
    from cellctl.config import load_config
    from cellctl.formats import CameraModel, TargetSpec
    from cellctl.geometry import apply_transform, invert_transform, make_transform
    from cellctl.kinematics import ik

    repo = Path(__file__).resolve().parents[1]
    pose_set = read_pose_set(repo / "config" / "poses" / "calibration.yaml")
    assert len(pose_set) == 20
    camera_in_tcp = load_config(repo / "config" / "cell.yaml").cameras[0].nominal_camera_in_tcp.matrix
    rotation = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    centre = make_transform(rotation, [1.45, 0.0, 0.9])
    outline = board_outline(TargetSpec("checkerboard", 0.065, inner_corners=(11, 8)))
    camera = CameraModel(640, 480, 570.0, 570.0, 319.5, 239.5)
    for tcp in pose_set.tcp_in_base:
        assert ik(tcp), "pose out of the robot's reach"
        local = apply_transform(invert_transform(tcp @ camera_in_tcp) @ centre, outline)
        pixels = project(local, camera)
        assert np.all(local[:, 2] > 0) and np.all((pixels >= 0) & (pixels < [640, 480]))


@pytest.mark.parametrize("flip", ["half_turn", "mirror", "mirror_rows"])
def test_checkerboard_corner_order_is_canonical_whatever_the_detector_returns(fixtures_dir, flip):
    """A detector may start its corner list at either end of the board (or mirrored): the order
    is made canonical from the board's colours, so every view has the same target frame."""
    from cellctl.calibration.targets import _canonical_order, detect_target, to_gray8
    from cellctl.formats import read_calibration_dataset

    dataset = read_calibration_dataset(fixtures_dir / "calib_eye_in_hand")
    view = dataset.views[2]
    image = dataset.load_image(view)
    detection = detect_target(image, dataset.target, dataset.camera)
    cols, rows = dataset.target.inner_corners
    grid = detection.pixels.reshape(rows, cols, 2)
    scrambled = {"half_turn": grid[::-1, ::-1], "mirror": grid[:, ::-1], "mirror_rows": grid[::-1, :]}[flip]
    restored = _canonical_order(to_gray8(image), scrambled.copy(), dataset.target, dataset.camera)
    assert np.allclose(restored, grid)


def test_robot_sigma_that_is_not_a_positive_number_is_refused(fixtures_dir, capsys):
    dataset = str(fixtures_dir / "calib_eye_in_hand")
    for sigma in (["0", "1"], ["nan", "1"], ["1", "inf"], ["1e9", "1"]):
        _fails_with(["calibrate", dataset, "--robot-sigma", *sigma], capsys, "--robot-sigma")
    for accuracy in (
        ["-1", "0"],
        ["0", "nan"],
        ["1e9", "1"],
        ["1", "51"],
    ):  # 1e9: wrote a sigma of 1e6 m (hostile6 F14)
        _fails_with(["calibrate", dataset, "--robot-accuracy", *accuracy], capsys, "--robot-accuracy")


def test_a_robot_model_that_cannot_have_made_the_poses_is_one_line(fixtures_dir, capsys):
    """The example dataset's poses are not all within an IRB 4600's reach: the robot model says so."""
    dataset = str(fixtures_dir / "calib_eye_in_hand")
    _fails_with(["calibrate", dataset, "--robot-model", "irb4600"], capsys, "outside the IRB 4600's reach")


def test_poses_with_a_radius_or_centre_that_cannot_be_used_are_refused(tmp_path, capsys):
    out = str(tmp_path / "poses.yaml")
    for radius in ("0", "-1", "nan"):
        _fails_with(["calibrate", "poses", "--pose-set", out, "--radius", radius], capsys, "--radius", "positive")
    _fails_with(
        ["calibrate", "poses", "--pose-set", out, "--target-centre", "nan", "0", "1"], capsys, "--target-centre"
    )
    assert not (tmp_path / "poses.yaml").exists()


def test_a_json_output_that_cannot_be_written_is_one_line(fixtures_dir, tmp_path, capsys):
    a = tmp_path / "a.json"
    assert main(["calibrate", str(fixtures_dir / "calib_eye_in_hand"), "--json", str(a)]) == 0
    argv = ["calibrate", "compare", str(a), str(a), "--json", str(tmp_path)]
    _fails_with(argv, capsys, str(tmp_path), "cannot write")
