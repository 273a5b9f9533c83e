"""Simulated hand-eye calibration datasets, rendered by the ToF simulator, with their truth.

A dataset is what the calibration recipe records (DESIGN.md's calibration dataset folder): for each
robot pose the amplitude image of the board and the TCP pose the controller reports. The reported
pose is the true one off by the robot's repeatability (ABB IRB 4600: 0.06 mm), so the calibration
sees what it would see on the cell. The truth goes beside the folder (FOLDER.truth.json), never in.

Frames: cellctl's target frame (cellctl/calibration/targets.py) has its origin at the outer corner
of the black corner square; drivers.sim.scenes' checkerboard frame has it at the first inner
corner, (square, square) away; ChArUco frames agree (both OpenCV's). Only the board's pose relative
to the camera matters to the image, so each view is rendered with the board fixed and the camera
at the view's true target_in_camera; the robot and the unknown transforms live in the truth.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellctl import kinematics
from cellctl.calibration.poses import (
    FACING_ALONG_X,
    board_outline,
    generate_calibration_poses,
    generate_eye_to_hand_poses,
    target_centre,
)
from cellctl.calibration.refine import project
from cellctl.calibration.targets import Detection, target_points
from cellctl.formats import CameraModel, TargetSpec, write_calibration_dataset, write_json
from cellctl.geometry import apply_transform, invert_transform, look_at, make_transform, rotvec_to_matrix
from drivers.sim.optics import helios_camera_model
from drivers.sim.render import render_frame, truth_path_for
from drivers.sim.scenes import CHARUCO_A1, CHECKERBOARD_A1, Scene, scene_by_name

ROBOT_SIGMA_M = 0.03e-3  # per axis: about 0.05 mm in 3D, the IRB 4600's 0.06 mm repeatability
ROBOT_SIGMA_RAD = 0.03e-3  # per axis: about 0.05 mrad
# Truth of the default simulated cell (cam0 on the flange: config/cell.yaml's nominal mount, off
# by a few mm and mrad as a real bracket is).
CAMERA_IN_TCP = make_transform(rotvec_to_matrix([0.004, -0.006, 0.010]), [0.0647, 0.0286, 0.1203])
# The board standing 1.45 m in front of the robot, facing it: target z (into the board) along +x.
TARGET_CENTRE_IN_BASE = make_transform(FACING_ALONG_X @ rotvec_to_matrix([0.0, 0.0, 0.02]), [1.45, 0.02, 0.9])
# Eye-to-hand: a camera on a post looking at the space in front of the robot; the board on the flange.
CAMERA_IN_BASE = make_transform(
    FACING_ALONG_X @ rotvec_to_matrix([0.0, 0.25, 0.0]),
    [0.35, 0.85, 1.25],
)
TARGET_CENTRE_IN_TCP = make_transform(rotvec_to_matrix([0.0, 0.0, 0.3]), [0.0, 0.0, 0.04])

# The spread of uncompensated IRB 4600s: per-parameter sigma of the OPW lengths (m) and joint offsets
# (rad), drawn per simulated calibration between these (tenths of a mm and of a mrad).
KINEMATIC_SIGMA_RANGE = (0.1e-3, 0.4e-3)

TARGETS = {"checkerboard": CHECKERBOARD_A1, "charuco": CHARUCO_A1}


def sim_target_in_board(target: TargetSpec) -> NDArray[Any]:
    """cellctl's target frame in drivers.sim.scenes' board frame (see the module doc)."""
    if target.kind == "checkerboard":
        return make_transform(None, [-target.square_m, -target.square_m, 0.0])
    return np.eye(4)


def board_scene(target: TargetSpec, target_in_world: NDArray[Any] | None = None) -> tuple[Scene, NDArray[Any]]:
    """The board scene with cellctl's target frame at target_in_world (default: the world origin).

    Returns (scene, target_in_world). To place the board by its centre (the frame that
    cellctl.calibration.generate_calibration_poses and the calibrate recipe's target_in_base use:
    z into the board), pass centre_in_world @ inv(T(target_centre(target))), or use board_scene_at.
    """
    target_in_world = np.eye(4) if target_in_world is None else np.asarray(target_in_world, float)
    # scenes' subject frame: +z towards the camera; its board frame is subject @ diag(1,-1,-1) @ T(-centre)
    sim_centre = target_centre(target) + sim_target_in_board(target)[:3, 3]
    flip = make_transform(np.diag([1.0, -1.0, -1.0]))
    board_in_world = target_in_world @ invert_transform(sim_target_in_board(target))
    subject = board_in_world @ make_transform(None, sim_centre) @ flip
    kind = "checkerboard" if target.kind == "checkerboard" else "charuco"
    scene = scene_by_name(kind, target=target, board_center_in_world=subject)
    board = scene.of_kind("board")[0]
    return scene, board.board_in_world @ sim_target_in_board(target)


def board_scene_at(target: TargetSpec, centre_in_world: NDArray[Any]) -> tuple[Scene, NDArray[Any]]:
    """The board scene with the board's centre frame (z into the board) at centre_in_world."""
    centre = make_transform(None, target_centre(target))
    return board_scene(target, np.asarray(centre_in_world, float) @ invert_transform(centre))


def _reachable(tcp: NDArray[Any]) -> bool:
    return kinematics.ik_nearest(tcp, kinematics.READY_JOINTS_RAD) is not None


def reported_pose(true_flange: NDArray[Any], error: kinematics.KinematicError | None) -> NDArray[Any]:
    """What the controller reports when the flange truly is at true_flange: the nominal kinematics of
    the joints that put the true arm there."""
    if error is None:
        return true_flange
    joints = kinematics.ik_nearest(true_flange, kinematics.READY_JOINTS_RAD, error.parameters())
    if joints is None:
        raise ValueError("a simulated pose is outside the arm's reach")
    return kinematics.fk(joints - np.asarray(error.offsets_rad))


def _noisy(pose: NDArray[Any], rng: np.random.Generator, sigma_m: float, sigma_rad: float) -> NDArray[Any]:
    rotation = pose[:3, :3] @ rotvec_to_matrix(rng.normal(0.0, sigma_rad, 3))
    return make_transform(rotation, pose[:3, 3] + rng.normal(0.0, sigma_m, 3))


def simulate_calibration_dataset(
    folder: str | Path,
    mount: str = "eye_in_hand",
    target_kind: str = "checkerboard",
    n: int = 20,
    seed: int = 0,
    camera: CameraModel | None = None,
    frames: int = 10,
    distance_m: float = 1.0,
    robot_sigma: tuple[float, float] = (ROBOT_SIGMA_M, ROBOT_SIGMA_RAD),
    samples: int = 2,
    kinematic_error: kinematics.KinematicError | None = None,
) -> dict[str, Any]:
    """Render a calibration dataset into folder and write its truth beside it; returns the truth.

    kinematic_error: the arm's geometry is off the controller's model by it (the reported poses are
    the model's, the views the true flange's; eye-in-hand poses are then those the IRB 4600 reaches)."""
    rng = np.random.default_rng(seed)
    camera = camera or helios_camera_model(distortion=True)
    target = TARGETS[target_kind]
    scene, target_in_world = board_scene(target)
    centre = make_transform(None, target_centre(target))
    outline = board_outline(target)
    if mount == "eye_in_hand":
        target_in_base = TARGET_CENTRE_IN_BASE @ invert_transform(centre)
        poses = generate_calibration_poses(
            TARGET_CENTRE_IN_BASE,
            n,
            distance_m,
            seed,
            CAMERA_IN_TCP,
            camera=camera,
            points_in_target=outline,
            reachable=None if kinematic_error is None else _reachable,
        ).tcp_in_base
        views = [invert_transform(CAMERA_IN_TCP) @ invert_transform(tcp) @ target_in_base for tcp in poses]
        truth: dict[str, Any] = {"mount": mount, "camera_in_tcp": CAMERA_IN_TCP, "target_in_base": target_in_base}
    elif mount == "eye_to_hand":
        target_in_tcp = TARGET_CENTRE_IN_TCP @ invert_transform(centre)
        poses = generate_eye_to_hand_poses(
            CAMERA_IN_BASE, TARGET_CENTRE_IN_TCP, n, distance_m, seed, camera=camera, points_in_target=outline
        ).tcp_in_base
        views = [invert_transform(CAMERA_IN_BASE) @ tcp @ target_in_tcp for tcp in poses]
        truth = {"mount": mount, "camera_in_base": CAMERA_IN_BASE, "target_in_tcp": target_in_tcp}
    else:
        raise ValueError(f"mount must be eye_in_hand or eye_to_hand, got {mount!r}")
    images = []
    for i, (tcp, target_in_camera) in enumerate(zip(poses, views, strict=True)):
        camera_in_world = target_in_world @ invert_transform(target_in_camera)
        frame = render_frame(scene, camera, camera_in_world, frames=frames, rng=rng, samples=samples)
        reported = reported_pose(tcp, kinematic_error)
        images.append((f"pose_{i:02d}.png", frame.intensity, _noisy(reported, rng, *robot_sigma)))
    camera_out = dataclasses.replace(camera, frames_averaged=frames)
    write_calibration_dataset(folder, mount, camera_out, target, images)
    truth.update(
        {
            "target": target.to_dict(),
            "tcp_in_base_true": [p for p in poses],
            "robot_sigma_per_axis": {"translation_m": robot_sigma[0], "rotation_rad": robot_sigma[1]},
            "frames": frames,
            "seed": seed,
        }
    )
    write_json(truth_path_for(folder), truth)
    return truth


# ---------------------------------------------------------------- corner-level datasets with a real cell's errors


@dataclass(frozen=True)
class CornerViews:
    """One simulated calibration at the corner level (no rendering) with the errors a real cell has.

    views: (image name, reported tcp_in_base, detected corners); camera: what camera.json would
    say (the nominal intrinsics); the truth (true intrinsics, the transforms, the robot's
    kinematic error) only scores.
    """

    mount: str
    views: list[tuple[str, NDArray[np.float64], Detection]]
    camera: CameraModel
    true_camera: CameraModel
    camera_transform: NDArray[np.float64]  # camera_in_tcp (eye_in_hand) or camera_in_base
    target_transform: NDArray[np.float64]  # target_in_base (eye_in_hand) or target_in_tcp
    robot_error: kinematics.KinematicError
    outliers: int
    outlier_corners: tuple[tuple[int, int], ...] = ()  # (view index, detection id) of each gross corner error


def simulate_corner_views(
    seed: int,
    mount: str = "eye_in_hand",
    n: int = 20,
    distance_m: float = 1.0,
    pixel_sigma: float = 0.1,
    focal_error: tuple[float, float] = (0.001, 0.005),
    centre_sigma_px: float = 1.0,
    distortion_sigma: tuple[float, float] = (0.01, 0.005),
    outliers: int = 3,
    outlier_px: float = 4.0,
    kinematic_sigma: tuple[float, float] = KINEMATIC_SIGMA_RANGE,
    robot_sigma: tuple[float, float] = (ROBOT_SIGMA_M, ROBOT_SIGMA_RAD),
    distance_spread: float = 0.1,
) -> CornerViews:
    """Corners of the A1 checkerboard seen by a Helios from n poses with a real cell's errors.

    The robot: an IRB 4600 whose OPW lengths (m) and joint offsets (rad) are off by a sigma drawn per
    calibration, uniformly within kinematic_sigma (low, high; each robot is another robot: 0.1-0.4 mm
    / mrad is about 0.25-1 mm absolute error), reporting the nominal kinematics of its joints, plus its
    repeatability. The camera: camera.json's focal lengths off by focal_error (a fraction, either
    sign), its principal point by centre_sigma_px and k1, k2 by distortion_sigma. The corners:
    pixel_sigma noise and `outliers` gross errors of outlier_px. The poses: the calibrate step's
    (calibration.poses), their distances within distance_m * (1 +- distance_spread).
    """
    rng = np.random.default_rng(seed)
    true_camera = helios_camera_model(distortion=True)
    focal = rng.uniform(*focal_error, 2) * rng.choice([-1.0, 1.0], 2)
    k = list(true_camera.distortion)
    k[0] += rng.normal(0.0, distortion_sigma[0])
    k[1] += rng.normal(0.0, distortion_sigma[1])
    camera = dataclasses.replace(
        true_camera,
        fx=true_camera.fx * (1 + focal[0]),
        fy=true_camera.fy * (1 + focal[1]),
        cx=true_camera.cx + rng.normal(0.0, centre_sigma_px),
        cy=true_camera.cy + rng.normal(0.0, centre_sigma_px),
        distortion=(k[0], k[1], k[2], k[3], k[4]),
    )
    target = CHECKERBOARD_A1
    centre = make_transform(None, target_centre(target))
    outline = board_outline(target)
    robot_error = kinematics.KinematicError.draw(rng, *rng.uniform(*kinematic_sigma, 2))

    # the mount itself differs per calibration, by a few mm and mrad as brackets do
    jitter = make_transform(rotvec_to_matrix(rng.normal(0.0, 0.01, 3)), rng.normal(0.0, 0.005, 3))
    if mount == "eye_in_hand":
        x = CAMERA_IN_TCP @ jitter
        y = TARGET_CENTRE_IN_BASE @ invert_transform(centre)
        poses = generate_calibration_poses(
            TARGET_CENTRE_IN_BASE,
            n,
            distance_m,
            seed,
            x,
            camera=true_camera,
            points_in_target=outline,
            reachable=_reachable,
            distance_spread=distance_spread,
        ).tcp_in_base
    elif mount == "eye_to_hand":
        x = CAMERA_IN_BASE @ jitter
        y = TARGET_CENTRE_IN_TCP @ invert_transform(centre)
        poses = generate_eye_to_hand_poses(
            x,
            TARGET_CENTRE_IN_TCP,
            n,
            distance_m,
            seed,
            camera=true_camera,
            points_in_target=outline,
            reachable=_reachable,
            distance_spread=distance_spread,
        ).tcp_in_base
    else:
        raise ValueError(f"mount must be eye_in_hand or eye_to_hand, got {mount!r}")
    points = target_points(target)
    views: list[tuple[str, NDArray[np.float64], Detection]] = []
    for i, reported in enumerate(poses):
        joints = kinematics.ik_nearest(reported, kinematics.READY_JOINTS_RAD)
        assert joints is not None  # the poses were generated reachable
        true_flange = _noisy(robot_error.true_flange(joints), rng, *robot_sigma)
        if mount == "eye_in_hand":
            target_in_camera = invert_transform(x) @ invert_transform(true_flange) @ y
        else:
            target_in_camera = invert_transform(x) @ true_flange @ y
        pixels = project(apply_transform(target_in_camera, points), true_camera)
        pixels = pixels + rng.normal(0.0, pixel_sigma, pixels.shape)
        ids = np.arange(len(points), dtype=np.int64)
        views.append((f"pose_{i:02d}.png", np.asarray(reported, float), Detection(ids, pixels, points)))
    gross = []
    for _ in range(outliers):  # a corner locked onto the wrong edge
        i = int(rng.integers(len(views)))
        name, tcp, detection = views[i]
        pixels = detection.pixels.copy()
        j = int(rng.integers(len(pixels)))
        direction = rng.normal(0.0, 1.0, 2)
        pixels[j] += outlier_px * direction / np.linalg.norm(direction)
        views[i] = (name, tcp, Detection(detection.ids, pixels, detection.points_target))
        gross.append((i, int(detection.ids[j])))
    return CornerViews(mount, views, camera, true_camera, x, y, robot_error, outliers, tuple(sorted(set(gross))))


# ---------------------------------------------------------------- the three-sphere validation scan

# The sphere scene 1.3 m in front of the robot at 0.8 m height, its +z (towards the cameras) along -x.
SPHERES_SUBJECT_IN_BASE = make_transform(
    np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]]), [1.3, 0.0, 0.8]
)


def sphere_scan_poses(n: int = 6, distance_m: float = 0.6, seed: int = 0) -> list[NDArray[Any]]:
    """camera_in_base poses around the sphere scene: n directions within 25 deg of its normal."""
    rng = np.random.default_rng(seed)
    poses = []
    for k in range(n):
        azimuth = 2 * np.pi * k / n + rng.uniform(-0.2, 0.2)
        tilt = np.radians(rng.uniform(12.0, 25.0))
        local = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
        eye = SPHERES_SUBJECT_IN_BASE[:3, :3] @ local * distance_m + SPHERES_SUBJECT_IN_BASE[:3, 3]
        poses.append(look_at(eye, SPHERES_SUBJECT_IN_BASE[:3, 3], up=(0.0, 0.0, 1.0)))
    return poses


def simulate_sphere_session(
    session_dir: str | Path,
    calibration: dict[str, Any],
    n: int = 6,
    seed: int = 0,
    camera: CameraModel | None = None,
    frames: int = 1,
    camera_name: str = "cam0",
    camera_in_tcp: NDArray[Any] = CAMERA_IN_TCP,
    robot_sigma: tuple[float, float] = (ROBOT_SIGMA_M, ROBOT_SIGMA_RAD),
    kinematic_error: kinematics.KinematicError | None = None,
) -> dict[str, Any]:
    """Scan the paper's three spheres (2 x 150 mm, 120 mm) from n poses into a session folder.

    The camera truly sits at camera_in_tcp; calibration (what `cellctl calibrate` wrote, e.g. from
    simulate_calibration_dataset) goes to calibration/CAM.json and is what georeferencing will use.
    Returns the truth (sphere centres and radii), also written beside the session.
    """
    from cellctl.formats import CapturePose, write_capture
    from drivers.sim.render import render_capture

    rng = np.random.default_rng(seed)
    camera = camera or helios_camera_model(distortion=True)
    scene = scene_by_name("spheres", subject_in_world=SPHERES_SUBJECT_IN_BASE)
    session = Path(session_dir)
    write_json(session / "calibration" / f"{camera_name}.json", calibration)
    for k, camera_in_base in enumerate(sphere_scan_poses(n, seed=seed)):
        tcp = camera_in_base @ invert_transform(camera_in_tcp)
        if kinematic_error is not None and not _reachable(tcp):
            continue  # an arm with a kinematic error needs joints: poses it does not reach are left out
        capture, _ = render_capture(scene, camera, camera_in_base, f"{k:03d}", frames, rng)
        capture.pose = CapturePose(camera_name, _noisy(reported_pose(tcp, kinematic_error), rng, *robot_sigma))
        write_capture(session / "captures" / "spheres" / f"{k:03d}", capture)
    spheres = scene.of_kind("sphere")
    truth = {
        "spheres": [{"center_m": s.center, "radius_m": s.radius} for s in spheres],
        "camera_in_tcp": camera_in_tcp,
        "frames": frames,
    }
    write_json(session.with_name(session.name + ".truth.json"), truth)
    return truth
