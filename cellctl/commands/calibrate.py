"""cellctl calibrate: hand-eye calibration of one camera, comparison of two, calibration poses.

    cellctl calibrate DATASET [--method tsai|park|horaud|andreff|daniilidis|shah|li] [--no-refine]
                              [--robot-sigma MM MRAD] [--robot-accuracy MM MRAD] [--robot-model irb4600]
                              [--fixed-intrinsics] [--json OUT]
    cellctl calibrate compare A.json B.json [--json OUT]
    cellctl calibrate poses --pose-set FILE [--n 20] [--radius 1.0] [--seed 0] [--config cell.yaml]
                            [--camera NAME] [--target target.json] [--target-centre X Y Z]
                            [--mount eye_in_hand|eye_to_hand]

The calibration prints progress on stderr and the contract's JSON (plus per-view figures) on
stdout or to --json. compare says whether two calibrations differ by more than 3 sigma. poses
writes calibration poses that keep the whole board in a Helios's view and that the IRB 4600-60/2.05
reaches from home, pose after pose, by joint moves clear of the cell (its collision model, the
spray clearance). For a camera fixed in the cell (eye_to_hand: the config camera's mount, or
--mount) the poses hold the board on the flange (the camera's nominal_target_in_tcp) in front of
the camera where it stands (its nominal_camera_in_base), --radius from it.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from cellctl.calibration.handeye import CalibrationResult
    from cellctl.config import CameraConfig, CellConfig
    from cellctl.formats import CalibrationDataset, PoseSet, TargetSpec

METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li")
# The default cell's board: centre 1.45 m in front of the robot, 0.9 m up, facing the robot (-x).
DEFAULT_TARGET_CENTRE_M = (1.45, 0.0, 0.9)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="hand-eye calibrate a camera from a dataset (or: compare A B, poses --pose-set FILE)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("dataset", metavar="DATASET", help="calibration dataset folder, or 'compare' / 'poses'")
    parser.add_argument("more", nargs="*", metavar="FILE", help="for compare: the two calibration JSON files")
    parser.add_argument("--method", choices=METHODS, default="tsai", help="closed-form method (default tsai)")
    parser.add_argument("--no-refine", action="store_true", help="closed form only, no bundle adjustment")
    parser.add_argument(
        "--robot-sigma",
        type=float,
        nargs=2,
        metavar=("MM", "MRAD"),
        default=(0.05, 0.05),
        help="per-pose robot sigma per axis the adjustment starts from; it estimates the one the views "
        "support (default 0.05 mm 0.05 mrad, the IRB 4600's repeatability)",
    )
    parser.add_argument(
        "--robot-accuracy",
        type=float,
        nargs=2,
        metavar=("MM", "MRAD"),
        default=(0.3, 0.3),
        help="the robot's error constant over the poses, per axis, which no hand-eye data separate from the "
        "mount and which is added to its sigma (default 0.3 mm 0.3 mrad: an IRB 4600 without Absolute Accuracy)",
    )
    parser.add_argument(
        "--robot-model",
        choices=("none", "irb4600"),
        default="none",
        help="irb4600: the poses are an IRB 4600's; estimate its kinematic errors in the adjustment "
        "(their prior replaces --robot-accuracy)",
    )
    parser.add_argument(
        "--fixed-intrinsics",
        action="store_true",
        help="keep camera.json's intrinsics (default: refine fx, fy, cx, cy, k1, k2 within their prior)",
    )
    parser.add_argument(
        "--max-offset",
        type=float,
        default=0.5,
        metavar="M",
        help="refuse a result that puts the camera (eye-in-hand) or the target (eye-to-hand) farther than M "
        "metres from the flange (default 0.5: a Helios bracket is about 0.1-0.2 m; a wrong square_m scales this)",
    )
    parser.add_argument("--json", metavar="OUT", help="write the JSON result here (else printed on stdout)")
    poses = parser.add_argument_group("poses")
    poses.add_argument("--pose-set", metavar="FILE", help="poses: pose set to write (.yaml or .json)")
    poses.add_argument("--n", type=int, default=20, help="poses: number of poses (default 20)")
    poses.add_argument("--radius", type=float, default=1.0, help="poses: camera-target distance, m (default 1.0)")
    poses.add_argument("--seed", type=int, default=0, help="poses: random seed (default 0)")
    poses.add_argument(
        "--target-centre",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        default=None,
        help="poses, eye_in_hand: board centre in the base frame, m; the board faces the robot (-x) "
        f"(default {' '.join(f'{v:g}' for v in DEFAULT_TARGET_CENTRE_M)})",
    )
    poses.add_argument(
        "--mount",
        choices=("eye_in_hand", "eye_to_hand"),
        default=None,
        help="poses: eye_in_hand (camera on the flange, board on the stand) or eye_to_hand (camera fixed in "
        "the cell, board on the flange); default: the config camera's mount",
    )
    poses.add_argument(
        "--config",
        metavar="FILE",
        help="poses: cell config for the camera's mount, its nominal camera_in_tcp (else the camera at the "
        "flange) or, eye_to_hand, its nominal_camera_in_base and nominal_target_in_tcp, and the collision "
        "model (else the default cell's)",
    )
    poses.add_argument("--target", metavar="FILE", help="poses: target.json of the board (default: A1 11 x 8, 65 mm)")
    poses.add_argument("--camera", default=None, help="poses: camera name in the config (default: the first)")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from cellctl.errors import CellctlError

    if args.dataset == "compare":
        return _compare(args)
    if args.dataset == "poses":
        return _poses(args)
    if args.more:
        raise CellctlError(f"unexpected arguments after DATASET: {' '.join(args.more)}")
    return _calibrate(args)


def _emit(payload: dict[str, Any], out: str | None) -> None:
    from cellctl.cli import emit_json

    emit_json(payload, out, indent=1)


ROBOT_ERROR_MAX = 50.0  # --robot-sigma and --robot-accuracy: mm and mrad at most


def _calibrate(args: argparse.Namespace) -> int:
    import numpy as np

    from cellctl.calibration import calibrate
    from cellctl.errors import CalibrationError, CellctlError
    from cellctl.formats import read_calibration_dataset

    # an industrial arm's pose error is well under ROBOT_ERROR_MAX mm / mrad (an IRB 4600: 0.05 repeatable,
    # 0.3-1 absolute): 1e9 wrote a sigma of 1e6 m
    sigma_mm, sigma_mrad = args.robot_sigma
    if not (0 < sigma_mm <= ROBOT_ERROR_MAX and 0 < sigma_mrad <= ROBOT_ERROR_MAX):
        raise CellctlError(
            f"--robot-sigma must be two numbers above 0 and at most {ROBOT_ERROR_MAX:g} (mm, mrad), "
            f"got {sigma_mm:g} {sigma_mrad:g}"
        )
    accuracy_mm, accuracy_mrad = args.robot_accuracy
    if not (0 <= accuracy_mm <= ROBOT_ERROR_MAX and 0 <= accuracy_mrad <= ROBOT_ERROR_MAX):
        raise CellctlError(
            f"--robot-accuracy must be two numbers from 0 to {ROBOT_ERROR_MAX:g} (mm, mrad), "
            f"got {accuracy_mm:g} {accuracy_mrad:g}"
        )
    if not 0 < args.max_offset <= 5:
        raise CellctlError(
            f"--max-offset must be a distance from the flange in metres (0 to 5), got {args.max_offset:g}"
        )
    dataset = read_calibration_dataset(args.dataset)
    print(
        f"{dataset.folder}: {len(dataset.views)} views, {dataset.mount}, {dataset.target.kind}; method {args.method}",
        file=sys.stderr,
    )
    try:
        result = calibrate(
            dataset,
            args.method,
            refine=not args.no_refine,
            robot_sigma=(sigma_mm / 1e3, sigma_mrad / 1e3),
            refine_intrinsics=not args.fixed_intrinsics,
            robot_model=args.robot_model == "irb4600",
            robot_accuracy=(accuracy_mm / 1e3, accuracy_mrad / 1e3),
        )
    except CalibrationError as error:
        folder = str(dataset.folder)
        raise CalibrationError(str(error) if str(error).startswith(folder) else f"{folder}: {error}") from None
    for rejected in result.rejected:
        print(f"  rejected {rejected['image']} ({rejected['stage']}): {rejected['reason']}", file=sys.stderr)
    for warning in result.warnings:
        print(f"  warning: {warning}", file=sys.stderr)
    t = result.camera_transform[:3, 3] * 1000
    sigma_t = result.sigma_translation_m * 1000
    sigma_r = result.sigma_rotation_rad * 1000
    print(
        f"  {result.camera_key} t = [{t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}] mm; {result.views_used} views, "
        f"reprojection RMS {result.reprojection_rms_px:.3f} px; {result.compute_s:.2f} s",
        file=sys.stderr,
    )
    if np.all(np.isfinite(sigma_t)):
        print(
            f"  sigma t = [{', '.join(f'{v:.3f}' for v in sigma_t)}] mm, "
            f"r = [{', '.join(f'{v:.3f}' for v in sigma_r)}] mrad",
            file=sys.stderr,
        )
    _check_offset(result, dataset, args.max_offset)
    payload = result.to_json()
    difference = payload["pnp_difference"]
    if result.noise and difference["mean_position_mm"] is not None:
        print(
            f"  PnP difference {difference['mean_position_mm']:.2f} mm / "
            f"{difference['mean_orientation_mrad']:.2f} mrad on average; the data support "
            f"{result.noise['pixel_px']:.3f} px per corner and "
            f"{result.noise['robot_mm']:.3f} mm / {result.noise['robot_mrad']:.3f} mrad per robot pose; "
            f"{result.noise['corners_rejected']} corners rejected",
            file=sys.stderr,
        )
    _emit(payload, args.json)
    return 0


def _check_offset(result: CalibrationResult, dataset: CalibrationDataset, max_offset_m: float) -> None:
    """CalibrationError when the flange-side transform (camera_in_tcp eye-in-hand, target_in_tcp eye-to-hand)
    is farther than max_offset_m: the solve then found a scale the robot's motion does not have (a square_m
    10 times too small put the camera 1.1 m off the flange with a fine reprojection error)."""
    import numpy as np

    from cellctl.errors import CalibrationError

    eye_in_hand = result.mount == "eye_in_hand"
    transform = result.camera_transform if eye_in_hand else result.target_transform
    offset_m = float(np.linalg.norm(transform[:3, 3]))
    if offset_m > max_offset_m:
        name, thing = ("camera_in_tcp", "camera") if eye_in_hand else ("target_in_tcp", "target")
        raise CalibrationError(
            f"{dataset.folder}: the calibration puts the {thing} {offset_m:.2f} m from the flange ({name}), "
            f"more than --max-offset {max_offset_m:g} m: check target.json's size ({dataset.target.square_m:g} m) "
            "against the printed board and that poses.json's pos_mm are millimetres; nothing written"
        )


def _compare(args: argparse.Namespace) -> int:
    from cellctl.calibration import compare_calibrations
    from cellctl.errors import CellctlError
    from cellctl.formats import read_json

    if len(args.more) != 2:
        raise CellctlError("calibrate compare needs two calibration JSON files: calibrate compare A.json B.json")
    a_path, b_path = args.more
    report = compare_calibrations(read_json(a_path, "calibration"), read_json(b_path, "calibration"), a_path, b_path)
    dt = [f"{v * 1000:+.3f}" for v in report["delta_translation_m"]]
    bt = [f"{v * 1000:.3f}" for v in report["bound_translation_m"]]
    dr = [f"{v * 1000:+.3f}" for v in report["delta_rotation_rad"]]
    br = [f"{v * 1000:.3f}" for v in report["bound_rotation_rad"]]
    print(f"delta t = [{', '.join(dt)}] mm   (3 sigma: [{', '.join(bt)}])", file=sys.stderr)
    print(f"delta r = [{', '.join(dr)}] mrad (3 sigma: [{', '.join(br)}])", file=sys.stderr)
    verdict = "differ SIGNIFICANTLY" if report["significant"] else "agree within 3 sigma"
    print(f"the calibrations {verdict}", file=sys.stderr)
    _emit(report, args.json)
    return 0


def _poses(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from cellctl.errors import CellctlError
    from cellctl.formats import write_pose_set

    if not args.pose_set:
        raise CellctlError("calibrate poses needs --pose-set FILE (a .yaml or .json pose set to write)")
    pose_path = Path(args.pose_set)
    if pose_path.suffix not in (".yaml", ".yml", ".json"):
        raise CellctlError(f"--pose-set {args.pose_set}: name a .yaml or .json file (the format follows the suffix)")
    if not pose_path.parent.is_dir():
        raise CellctlError(f"--pose-set {args.pose_set}: folder {pose_path.parent} does not exist")
    if not 6 <= args.n <= 200:  # as the calibrate recipe step's count
        raise CellctlError(f"--n must be 6 to 200 (a calibration needs six poses), got {args.n}")
    if not 0 < args.radius < np.inf:
        raise CellctlError(f"--radius must be a positive distance in m, got {args.radius:g}")
    if args.target_centre is not None and not np.all(np.isfinite(args.target_centre)):
        raise CellctlError(f"--target-centre must be three finite numbers (m), got {args.target_centre}")
    from cellctl.config import load_config

    config = load_config(args.config)
    camera = _pose_camera(config, args.config, args.camera)
    mount = args.mount or camera.mount
    if mount == "eye_in_hand" and camera.mount == "eye_to_hand":
        raise CellctlError(
            f"calibrate poses --mount eye_in_hand: camera {camera.name} of {args.config} is eye_to_hand (fixed in the "
            "cell): its poses would be a flange camera's; name an eye_in_hand camera with --camera"
        )
    target = _target(args.target)
    try:
        if mount == "eye_to_hand":
            pose_set, comment = _eye_to_hand_pose_set(args, config, camera, target)
        else:
            pose_set, comment = _eye_in_hand_pose_set(args, config, camera, target)
    except ValueError as error:
        raise CellctlError(f"calibrate poses: {error}") from None
    write_pose_set(args.pose_set, pose_set, comment)
    print(f"wrote {len(pose_set)} {mount} poses to {args.pose_set}", file=sys.stderr)
    return 0


def _eye_in_hand_pose_set(
    args: argparse.Namespace, config: CellConfig, camera: CameraConfig, target: TargetSpec
) -> tuple[PoseSet, str]:
    """Flange poses around the board on the stand (--target-centre), the camera on the flange at its
    nominal camera_in_tcp (with no --config: at the flange)."""
    import numpy as np

    from cellctl.calibration import generate_calibration_poses
    from cellctl.calibration.poses import FACING_ALONG_X, board_outline
    from cellctl.geometry import make_transform
    from cellctl.planning.views import DEFAULT_CAMERA  # Helios-like intrinsics: the whole board must be in view

    centre_m = list(args.target_centre or DEFAULT_TARGET_CENTRE_M)
    refusals: Counter[str] = Counter()
    camera_in_tcp = np.asarray(camera.nominal_camera_in_tcp.matrix, float) if args.config else np.eye(4)
    pose_set = generate_calibration_poses(
        make_transform(FACING_ALONG_X, centre_m),  # the board faces the robot
        args.n,
        args.radius,
        args.seed,
        camera_in_tcp,
        camera=DEFAULT_CAMERA,
        points_in_target=board_outline(target),
        reachable=_reached_clear_of_the_cell(config, refusals),
        refusals=refusals,
    )
    comment = (
        f"{args.n} hand-eye calibration poses (flange, tool0) on a half-sphere of radius {args.radius} m around\n"
        f"the board centre {centre_m} m; written by `cellctl calibrate poses` (seed {args.seed})."
    )
    return pose_set, comment


def _eye_to_hand_pose_set(
    args: argparse.Namespace, config: CellConfig, camera: CameraConfig, target: TargetSpec
) -> tuple[PoseSet, str]:
    """Flange poses that show the board on the flange (the camera's nominal_target_in_tcp) to the camera
    fixed where its nominal_camera_in_base says, --radius from it, the whole board in view (what the
    calibrate recipe step generates itself, here also clear of the cell along the joint moves)."""
    import numpy as np

    from cellctl.calibration import generate_eye_to_hand_poses
    from cellctl.calibration.poses import board_outline
    from cellctl.errors import CellctlError
    from cellctl.planning.views import DEFAULT_CAMERA

    where = args.config or "the default cell (no --config)"
    if args.target_centre is not None:
        raise CellctlError(
            f"calibrate poses: --target-centre places the board on the stand (eye_in_hand); camera {camera.name} "
            "is eye_to_hand: its board is on the flange (nominal_target_in_tcp in the config)"
        )
    if camera.nominal_camera_in_base is None:
        raise CellctlError(
            f"calibrate poses --mount eye_to_hand: camera {camera.name} of {where} has no nominal_camera_in_base "
            "(where the fixed camera stands, base frame)"
        )
    refusals: Counter[str] = Counter()
    pose_set = generate_eye_to_hand_poses(
        np.asarray(camera.nominal_camera_in_base.matrix, float),
        np.asarray(camera.nominal_target_in_tcp.matrix, float),
        args.n,
        distance_m=args.radius,
        seed=args.seed,
        camera=DEFAULT_CAMERA,
        points_in_target=board_outline(target),
        reachable=_reached_clear_of_the_cell(config, refusals),
        refusals=refusals,
    )
    position = [round(float(v), 4) for v in camera.nominal_camera_in_base.pos_m]
    comment = (
        f"{args.n} eye-to-hand calibration poses (flange, tool0) holding the board (nominal_target_in_tcp)\n"
        f"{args.radius} m in front of the fixed camera {camera.name} at {position} m; written by\n"
        f"`cellctl calibrate poses` (seed {args.seed})."
    )
    return pose_set, comment


def _target(path: str | None) -> TargetSpec:
    from pathlib import Path

    from cellctl.formats import TargetSpec, read_json

    if path is None:  # the paper's A1 checkerboard: 65 mm squares, 11 x 8 inner corners
        return TargetSpec("checkerboard", 0.065, inner_corners=(11, 8))
    return TargetSpec.from_dict(read_json(path, "target.json"), Path(path))


def _reached_clear_of_the_cell(config: CellConfig, refusals: Counter[str]) -> Callable[[NDArray[Any]], bool]:
    """A test of the next flange pose, as the calibrate recipe step moves there: a joint move from the
    pose accepted before (the first from the home joints) to the nearest inverse kinematics solution,
    within the limits less the planning margin, spray.clearance_m clear of the cell and of the robot
    itself (cellctl.planning.collision.joint_moves_clear: ask in order, keep every pose it accepts);
    refusals counts why poses were refused."""
    import numpy as np

    from cellctl.planning.collision import CollisionModel, joint_moves_clear

    model = CollisionModel.from_config(config)
    return joint_moves_clear(model, config.spray.clearance_m, np.radians(config.robot.home_joints_deg), refusals)


def _pose_camera(config: CellConfig, config_path: str | None, camera_name: str | None) -> CameraConfig:
    """The config's camera named --camera (default: its first)."""
    from cellctl.errors import ConfigError

    cameras = config.cameras
    camera = cameras[0] if camera_name is None else next((c for c in cameras if c.name == camera_name), None)
    if camera is None:
        where = config_path or "the default cell (no --config)"
        raise ConfigError(f"{where}: no camera named {camera_name!r} ({', '.join(c.name for c in cameras)})")
    return camera
