"""Hand-eye calibration of one camera: detection, closed form, refinement, gross errors, sigma.

Steps (each view that fails one is listed in `rejected` with the reason, never silently used):
1. detect the target's corners (sub-pixel) in every image; PnP gives each view's target_in_camera;
   views whose PnP fit is poor (RMS far above the others) count as "found badly";
2. check the robot motion (enough rotation, about more than one axis) and solve the closed form;
   if that method's solution does not explain the views (a known failure of some methods on
   noisy data), the best of the other closed forms seeds the refinement instead, with a warning;
3. refine both unknowns on the reprojection error with a robust loss (refine.py: gross corners
   dropped against the robot pose error the views show, the intrinsics refined within their prior,
   the robot's poses corrected, the pixel
   and robot sigmas estimated from the data), drop the worst view while its residual RMS or its
   pose correction is an outlier among the views, and re-adjust;
4. sigma from the final adjustment's covariance (widened where it rests on variances estimated
   with few degrees of freedom); without a robot model, plus the part of the
   robot's absolute error that no hand-eye data separate from the mount (see robot_accuracy);
   per view, the camera-to-target pose the calibration predicts against the view's own PnP
   (with the refined intrinsics).

Defaults and why: the intrinsics are refined (fx, fy, cx, cy, k1, k2 with priors of 0.5 % of the
focal length and of the width, 0.02 and 0.01): a 0.3 % focal error moves a 1 m view by 3 mm along
the optical axis, and 20 views at 0.9-1.1 m determine the focal length to about 0.05 %; views that
do not determine them leave their prior in the sigma. The robot model (robot_error.py, the
IRB 4600's kinematic errors) is off unless asked for: a dataset does not say which robot recorded it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellctl.calibration.closed_form import (
    METHODS,
    DegenerateMotion,
    check_motion,
    consistency,
    solve_closed_form,
    view_differences,
)
from cellctl.calibration.refine import Adjustment, Corners, adjust, intrinsic_value, project
from cellctl.calibration.robot_error import RobotKinematics, check_dataset_joints
from cellctl.calibration.targets import Detection, DetectionFailure, detect_target, symmetry_warning
from cellctl.errors import CalibrationError
from cellctl.formats import CalibrationDataset, CameraModel, metres_as_millimetres
from cellctl.geometry import apply_transform, invert_transform, make_transform, skew
from cellctl.kinematics import KinematicError

log = logging.getLogger(__name__)

MIN_VIEWS = 6  # the paper: at least six poses
PNP_BAD_FACTOR = 4.0  # a view's PnP RMS this many times the median's (and above the floor) is "found badly"
PNP_BAD_FLOOR_PX = 1.0
OUTLIER_FACTOR = 3.0  # a view's adjusted RMS this many times the median's (and above the floor) is dropped
OUTLIER_FLOOR_PX = 0.5
RIGID_FACTOR = 5.0  # adjusted RMS this many times the views' own PnP RMS (and above the floor): wrong geometry
RIGID_FLOOR_PX = 1.0
ROBOT_OUTLIER_FLOOR = 2.0  # a view whose pose correction exceeds 3 x the median and 2 pose sigmas is dropped
ROBOT_SIGMA_M = 0.05e-3  # the per-pose robot sigma the adjustment starts from (IRB 4600 repeatability);
ROBOT_SIGMA_RAD = 0.05e-3  # it then estimates the sigma the views support
# The robot's error that is constant over the poses, per axis: an IRB 4600 without Absolute Accuracy.
ROBOT_ACCURACY = (0.3e-3, 0.3e-3)
ROBOT_IMPLAUSIBLE = (0.05, 0.05)  # a per-pose robot sigma above 50 mm or 50 mrad: not one rigid mount
# A per-pose robot sigma above 0.5 mm or 1 mrad is no robot's repeatability: the poses and the images
# disagree (poses read while moving, a wrong tool frame or Euler convention, a loose target); a warning.
ROBOT_DISAGREE = (0.5e-3, 1.0e-3)
# An intrinsic the views move this many prior sigmas off camera.json's: camera.json describes another
# lens (or its distortion model is missing); a warning, as the prior then holds the estimate short.
INTRINSICS_OFF_K = 3.0
# A view the adjustment keeps fewer than this share of the corners of is a gross error (a wrong or
# swapped robot pose): the robust pass zeroes its weight, so its RMS and pose correction look harmless.
MIN_KEPT_SHARE = 0.5
# The views' PnP translations and the robot's disagree in scale by more than this (and 3 of the factor's
# sd): target.json's size is not the printed one. A focal length 0.5 % off moves the factor by no more;
# the real circle-grid set, whose poses are off by centimetres, reads -2 % eye-in-hand, -6 % as its
# eye-to-hand disguise (tests/test_eye_to_hand_real.py); its printed 20 mm for 25.4 reads +24 %.
SCALE_DISAGREE = 0.10
INTRINSICS_PRIOR = {"focal": 0.005, "centre": 0.005, "k1": 0.02, "k2": 0.01}
BROKEN_POSITION_M = 0.02  # closed-form solution that misses views by more than this is not used as a seed
BROKEN_ANGLE_RAD = 0.02


@dataclass(frozen=True)
class ViewObservation:
    """One usable view: its robot pose, its corners and its own PnP pose of the target."""

    image: str
    tcp_in_base: NDArray[np.float64]
    detection: Detection
    target_in_camera: NDArray[np.float64]
    pnp_rms_px: float
    corners_dropped: int = 0  # corners the detection checks dropped (quality.corner_outliers)
    joints_rad: NDArray[np.float64] | None = None  # the controller's joints there, when the dataset gives them


@dataclass
class CalibrationResult:
    """A hand-eye calibration with its uncertainty (to_json gives the `cellctl calibrate` contract)."""

    mount: str
    camera_transform: NDArray[np.float64]  # camera_in_tcp (eye_in_hand) or camera_in_base (eye_to_hand)
    target_transform: NDArray[np.float64]  # target_in_base (eye_in_hand) or target_in_tcp (eye_to_hand)
    method: str
    refined: bool
    views_used: int
    rejected: list[dict[str, str]]
    reprojection_rms_px: float
    sigma_translation_m: NDArray[np.float64]
    sigma_rotation_rad: NDArray[np.float64]
    sigma_target_translation_m: NDArray[np.float64]
    sigma_target_rotation_rad: NDArray[np.float64]
    closed_form_camera_transform: NDArray[np.float64]
    views: list[dict[str, Any]]
    warnings: list[str] = field(default_factory=list)
    compute_s: float = 0.0
    camera: CameraModel | None = None  # the intrinsics after the adjustment
    intrinsics_sigma: dict[str, float] = field(default_factory=dict)
    noise: dict[str, float] = field(default_factory=dict)  # the pixel and robot sigmas the data support
    robot_model: str | None = None
    # per used view, the detection ids of the corners the adjustment dropped as gross errors (not in the JSON)
    corners_rejected_ids: dict[str, list[int]] = field(default_factory=dict)
    kinematic_error: KinematicError | None = None  # with the robot model: the arm's estimated errors (not in the JSON)
    # the variance of camera_transform's tx ty tz rx ry rz by source (before the tail factors), each
    # source's degrees of freedom, and the factors on the sigma (refine._tail_factors; not in the JSON)
    variance_parts: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    variance_dof: dict[str, float] = field(default_factory=dict)
    tail_factors: NDArray[np.float64] = field(default_factory=lambda: np.ones(6))

    @property
    def camera_key(self) -> str:
        return "camera_in_tcp" if self.mount == "eye_in_hand" else "camera_in_base"

    @property
    def target_key(self) -> str:
        return "target_in_base" if self.mount == "eye_in_hand" else "target_in_tcp"

    def to_json(self) -> dict[str, Any]:
        position = [v["pnp_position_diff_mm"] for v in self.views]
        angle = [v["pnp_orientation_diff_mrad"] for v in self.views]
        return {
            "mount": self.mount,
            self.camera_key: self.camera_transform.tolist(),
            self.target_key: self.target_transform.tolist(),
            "method": self.method,
            "refined": self.refined,
            "views_used": self.views_used,
            "rejected": self.rejected,
            "reprojection_rms_px": self.reprojection_rms_px,
            "sigma": {
                "translation_m": _finite_or_none(self.sigma_translation_m),
                "rotation_rad": _finite_or_none(self.sigma_rotation_rad),
            },
            "sigma_target": {
                "translation_m": _finite_or_none(self.sigma_target_translation_m),
                "rotation_rad": _finite_or_none(self.sigma_target_rotation_rad),
            },
            f"closed_form_{self.camera_key}": self.closed_form_camera_transform.tolist(),
            "pnp_difference": {
                "mean_position_mm": float(np.mean(position)) if position else None,
                "mean_orientation_mrad": float(np.mean(angle)) if angle else None,
            },
            "intrinsics": None if self.camera is None else _intrinsics_json(self.camera, self.intrinsics_sigma),
            "noise": self.noise,
            "robot_model": self.robot_model,
            "views": self.views,
            "warnings": self.warnings,
            "compute_s": self.compute_s,
        }


def _intrinsics_json(camera: CameraModel, sigma: dict[str, float]) -> dict[str, Any]:
    return {
        "fx": camera.fx,
        "fy": camera.fy,
        "cx": camera.cx,
        "cy": camera.cy,
        "distortion": list(camera.distortion),
        "sigma": sigma,
    }


def _finite_or_none(values: NDArray[Any]) -> list[float | None]:
    """JSON has no NaN: an unknown sigma (closed form without adjustment) is null."""
    return [float(v) if np.isfinite(v) else None for v in values]


# ---------------------------------------------------------------- detection


def observe(dataset: CalibrationDataset) -> tuple[list[ViewObservation], list[dict[str, str]]]:
    """Detect the target in every view; returns the usable views and the rejected ones."""
    observations, rejected = [], []
    for view in dataset.views:
        image = dataset.load_image(view)
        if image.shape[:2] != (dataset.camera.height, dataset.camera.width):
            raise CalibrationError(
                f"{dataset.folder / view.image}: image is {image.shape[1]}x{image.shape[0]} but camera.json says "
                f"{dataset.camera.width}x{dataset.camera.height}"
            )
        try:
            detection = detect_target(image, dataset.target, dataset.camera)
            detection, dropped = checked_detection(image, detection, dataset.camera)
            target_in_camera, rms = pnp(detection, dataset.camera)
        except DetectionFailure as failure:
            log.warning("%s: %s; view skipped", view.image, failure)
            rejected.append({"image": view.image, "stage": "detection", "reason": str(failure)})
            continue
        observations.append(
            ViewObservation(view.image, view.tcp_in_base, detection, target_in_camera, rms, dropped, view.joints_rad)
        )
    return observations, rejected


def checked_detection(image: NDArray[Any], detection: Detection, camera: CameraModel) -> tuple[Detection, int]:
    """The detection without the corners off the target plane's homography, and how many went;
    raises DetectionFailure for a blurred or badly exposed view, or one that lost too many corners."""
    from cellctl.calibration import quality
    from cellctl.calibration.targets import to_gray8

    if problem := quality.image_problem(image, to_gray8(image), detection, quality.spacing_px(detection)):
        raise DetectionFailure(problem)
    outliers = quality.corner_outliers(detection, camera)
    if outliers.mean() > quality.MAX_DROPPED_SHARE:
        raise DetectionFailure(
            f"target found badly: {int(outliers.sum())} of {len(outliers)} corners off the target plane's homography"
        )
    if not outliers.any():
        return detection, 0
    keep = ~outliers
    return Detection(detection.ids[keep], detection.pixels[keep], detection.points_target[keep]), int(outliers.sum())


def pnp(detection: Detection, camera: CameraModel) -> tuple[NDArray[Any], float]:
    """target_in_camera of one view (IPPE, then Levenberg-Marquardt) and its reprojection RMS."""
    import cv2

    ok, rvec, tvec = cv2.solvePnP(
        detection.points_target, detection.pixels, camera.matrix, camera.distortion_array, flags=cv2.SOLVEPNP_IPPE
    )
    if not ok:
        raise DetectionFailure("corners found but no camera pose fits them")
    rvec, tvec = cv2.solvePnPRefineLM(
        detection.points_target, detection.pixels, camera.matrix, camera.distortion_array, rvec, tvec
    )
    transform = make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel())
    points_camera = apply_transform(transform, detection.points_target)
    if np.any(points_camera[:, 2] <= 0):
        raise DetectionFailure("corners found but the fitted target lies behind the camera")
    error = project(points_camera, camera) - detection.pixels
    return transform, float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def reject_bad_pnp(observations: list[ViewObservation]) -> tuple[list[ViewObservation], list[dict[str, str]]]:
    """Views whose own PnP fit is far worse than the others' (a distorted or partly wrong detection)."""
    if len(observations) < 3:
        return observations, []
    median = float(np.median([o.pnp_rms_px for o in observations]))
    limit = max(PNP_BAD_FLOOR_PX, PNP_BAD_FACTOR * median)
    kept, rejected = [], []
    for o in observations:
        if o.pnp_rms_px > limit:
            rejected.append(
                {
                    "image": o.image,
                    "stage": "detection",
                    "reason": f"target found badly: PnP RMS {o.pnp_rms_px:.2f} px > {limit:.2f} px",
                }
            )
        else:
            kept.append(o)
    return kept, rejected


# ---------------------------------------------------------------- solving


def motions_of(observations: list[ViewObservation], mount: str) -> list[NDArray[Any]]:
    """B_i of closed_form's model for each view."""
    if mount == "eye_in_hand":
        return [invert_transform(o.tcp_in_base) for o in observations]
    return [o.tcp_in_base for o in observations]


def solve(
    observations: list[ViewObservation],
    camera: CameraModel,
    mount: str,
    method: str = "tsai",
    refine: bool = True,
    rejected: list[dict[str, str]] | None = None,
    warnings: list[str] | None = None,
    robot_sigma: tuple[float, float] = (ROBOT_SIGMA_M, ROBOT_SIGMA_RAD),
    refine_intrinsics: bool = True,
    robot_model: bool = False,
    robot_accuracy: tuple[float, float] = ROBOT_ACCURACY,
    intrinsics_prior: dict[str, float] | None = None,
) -> CalibrationResult:
    """Calibrate from detected views (pure geometry: no images needed).

    robot_sigma: the per-pose robot sigma (m, rad) the adjustment starts from; robot_model: the
    reported poses are an IRB 4600's nominal kinematics, whose 12 parameter errors the adjustment
    estimates; robot_accuracy: without it, the robot's constant error per axis (m, rad), added to
    the mount's sigma; intrinsics_prior: overrides of INTRINSICS_PRIOR (fractions of the focal
    length and the width, k1, k2).
    """
    started = time.perf_counter()
    if method not in METHODS:
        raise CalibrationError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    rejected = list(rejected or [])
    warnings = list(warnings or [])
    observations, bad = reject_bad_pnp(observations)
    rejected += bad
    _require_views(observations, rejected)
    _require_millimetres(observations)
    motions = motions_of(observations, mount)
    try:
        report = check_motion(motions, mount)
    except DegenerateMotion as error:
        raise CalibrationError(f"degenerate robot motion: {error}") from None
    warnings += report.warnings
    poses = [o.target_in_camera for o in observations]
    import cv2

    try:
        x0, y0 = solve_closed_form(method, motions, poses)
    except cv2.error as error:
        raise CalibrationError(f"closed form {method} failed on the poses ({error.err}); try another method") from None
    closed_form_x = x0
    seed_method = method
    position, angle = consistency(x0, y0, motions, poses)
    if refine and (position > BROKEN_POSITION_M or angle > BROKEN_ANGLE_RAD or not np.all(np.isfinite(x0))):
        seed_method, x0, y0 = _best_closed_form(motions, poses)
        warnings.append(
            f"closed form {method} misses the views by {position * 1000:.1f} mm / {angle * 1000:.1f} mrad; "
            f"the refinement starts from {seed_method} instead"
        )
    if not refine:
        return _result_without_refinement(observations, camera, mount, method, x0, y0, rejected, warnings, started)
    prior = intrinsics_sigma(camera, {**INTRINSICS_PRIOR, **(intrinsics_prior or {})}) if refine_intrinsics else {}
    options = _Options(robot_sigma, prior, robot_model)
    adjustment, observations = _adjust_with_outlier_rejection(observations, camera, mount, x0, y0, rejected, options)
    _require_one_rigid_mount(adjustment, observations, mount)
    if adjustment.robot_sigma[0] > ROBOT_DISAGREE[0] or adjustment.robot_sigma[1] > ROBOT_DISAGREE[1]:
        warnings.append(
            f"the views need each robot pose moved by {adjustment.robot_sigma[0] * 1000:.2f} mm / "
            f"{adjustment.robot_sigma[1] * 1000:.2f} mrad per axis (a robot repeats to about 0.05): the poses and "
            "images disagree (poses read while the robot moved, the wrong tool frame or rotation convention, a "
            "loose target?); the sigma includes it, the accuracy is limited by it"
        )
    warnings += _intrinsics_warnings(camera, adjustment)
    elapsed_s = time.perf_counter() - started
    constant = None if robot_model else robot_accuracy
    result = _result(observations, mount, method, adjustment, closed_form_x, rejected, warnings, elapsed_s, constant)
    result.robot_model = "irb4600" if robot_model else None
    return result


@dataclass(frozen=True)
class _Options:
    robot_sigma: tuple[float, float]
    intrinsics_sigma: dict[str, float]
    robot_model: bool


def intrinsics_sigma(camera: CameraModel, prior: dict[str, float]) -> dict[str, float]:
    """Prior sigmas of fx, fy, cx, cy (px), k1, k2 from fractions of the focal length and the width."""
    return {
        "fx": prior["focal"] * camera.fx,
        "fy": prior["focal"] * camera.fy,
        "cx": prior["centre"] * camera.width,
        "cy": prior["centre"] * camera.width,
        "k1": prior["k1"],
        "k2": prior["k2"],
    }


def _require_one_rigid_mount(adjustment: Adjustment, observations: list[ViewObservation], mount: str) -> None:
    """The views must agree on one camera mount: the adjusted reprojection RMS near the views' own
    PnP RMS. Far above it, the dataset's geometry is wrong (mount, units, which pose was recorded)."""
    if adjustment.robot_sigma[0] > ROBOT_IMPLAUSIBLE[0] or adjustment.robot_sigma[1] > ROBOT_IMPLAUSIBLE[1]:
        other = "eye_to_hand" if mount == "eye_in_hand" else "eye_in_hand"
        raise CalibrationError(
            f"the views do not fit one rigid {mount} mount: they need the robot poses moved by "
            f"{adjustment.robot_sigma[0] * 1000:.0f} mm / {adjustment.robot_sigma[1] * 1000:.0f} mrad per axis; "
            f"check poses.json (mount {mount} or {other}? tcp = flange pose in the base frame, pos_mm in millimetres?) "
            "and the target's size in target.json"
        )
    kept = adjustment.residuals_px[adjustment.kept]
    adjusted = float(np.sqrt(np.mean(np.sum(kept**2, axis=1))))
    counts = np.array([len(o.detection.ids) for o in observations])
    own = float(np.sqrt(np.sum(counts * np.array([o.pnp_rms_px for o in observations]) ** 2) / counts.sum()))
    limit = max(RIGID_FLOOR_PX, RIGID_FACTOR * own)
    if adjusted > limit:
        other = "eye_to_hand" if mount == "eye_in_hand" else "eye_in_hand"
        raise CalibrationError(
            f"the views do not fit one rigid {mount} mount: reprojection RMS {adjusted:.2f} px after adjustment "
            f"against {own:.2f} px for the views' own poses; check poses.json (mount {mount} or {other}? "
            "tcp = flange pose in the base frame, pos_mm in millimetres?)"
        )


def _intrinsics_warnings(camera: CameraModel, adjustment: Adjustment) -> list[str]:
    """camera.json's intrinsics the views moved more than INTRINSICS_OFF_K prior sigmas."""
    off = []
    for name in adjustment.intrinsics:
        nominal, value = intrinsic_value(camera, name), intrinsic_value(adjustment.camera, name)
        shift = (value - nominal) / adjustment.prior_sigma[name]
        if abs(shift) > INTRINSICS_OFF_K:
            off.append(f"{name} {value:.4g} for {nominal:.4g} ({shift:+.1f} prior sigmas)")
    if not off:
        return []
    return [
        "the views disagree with camera.json's intrinsics: "
        + ", ".join(off)
        + "; its prior holds the estimate short and the sigma may not cover: calibrate the camera's intrinsics "
        "(and its distortion model) again"
    ]


def _require_distinct_views(dataset: CalibrationDataset, found: set[str] | None = None) -> None:
    """Each photograph counts once: a view repeated in poses.json (the same image, or a byte-identical
    copy under another name) would enter the adjustment as new data and shrink the sigma (hostile6
    F4: the real set's 15 views listed twice read sigma 8-9 mm for its 9-14). Without found, the
    names; with it, the copies among the views whose target was found (blank frames are rejected by
    the detection, with their reason, not here)."""
    import hashlib

    poses_json = dataset.folder / "poses.json"
    names: dict[str, int] = {}
    digests: dict[bytes, int] = {}
    for index, view in enumerate(dataset.views):
        name = str(view.image)
        if name in names:
            raise CalibrationError(
                f"{poses_json}: poses[{index}] repeats poses[{names[name]}] (the same image {name}); "
                "each view counts once, a repeated one would shrink the sigma as if it were new data"
            )
        names[name] = index
        if found is None or name not in found:
            continue
        try:
            digest = hashlib.sha256((dataset.folder / view.image).read_bytes()).digest()
        except OSError:
            continue  # observe names an unreadable image
        if digest in digests:
            first = digests[digest]
            raise CalibrationError(
                f"{poses_json}: poses[{index}]'s image {name} is a copy of poses[{first}]'s "
                f"{dataset.views[first].image}; each view counts once, a repeated one would shrink the sigma "
                "as if it were new data"
            )
        digests[digest] = index


def _require_millimetres(observations: list[ViewObservation]) -> None:
    """A flange at the robot's base origin cannot be: every pose within formats.METRES_AS_MM_M of it
    means poses.json's pos_mm was written in metres (formats.metres_as_millimetres: reconstruct's rule too)."""
    farthest = metres_as_millimetres([o.tcp_in_base for o in observations])
    if farthest is not None:
        raise CalibrationError(
            f"poses.json: every tcp pos_mm is within {farthest * 1000:.1f} mm of the robot's base origin, "
            "where no flange can be: pos_mm must be millimetres (it looks like metres)"
        )


def _require_views(observations: list[ViewObservation], rejected: list[dict[str, str]]) -> None:
    if len(observations) < MIN_VIEWS:
        detail = "; ".join(f"{r['image']}: {r['reason']}" for r in rejected[:4])
        raise CalibrationError(
            f"only {len(observations)} usable views, a calibration needs at least {MIN_VIEWS}"
            + (f" (rejected: {detail})" if detail else "")
        )


def _best_closed_form(motions: list[NDArray[Any]], poses: list[NDArray[Any]]) -> tuple[str, NDArray[Any], NDArray[Any]]:
    best = None
    for name in METHODS:
        try:
            x, y = solve_closed_form(name, motions, poses)
        except Exception:  # noqa: BLE001 - a failing OpenCV method just does not compete
            continue
        if not np.all(np.isfinite(x)):
            continue
        position, angle = consistency(x, y, motions, poses)
        score = position / BROKEN_POSITION_M + angle / BROKEN_ANGLE_RAD
        if best is None or score < best[0]:
            best = (score, name, x, y)
    if best is None:
        raise CalibrationError("no closed-form hand-eye method found a solution; check the poses and images")
    return best[1], best[2], best[3]


def _corners(observations: list[ViewObservation]) -> Corners:
    return Corners(
        np.concatenate([np.full(len(o.detection.ids), i) for i, o in enumerate(observations)]),
        np.concatenate([o.detection.points_target for o in observations]),
        np.concatenate([o.detection.pixels for o in observations]),
    )


def _per_view_rms(adjustment: Adjustment, corners: Corners, n_views: int) -> NDArray[Any]:
    """Each view's RMS over its corners the adjustment kept."""
    squared = np.sum(adjustment.residuals_px**2, axis=1) * adjustment.kept
    sums = np.bincount(corners.view, weights=squared, minlength=n_views)
    counts = np.bincount(corners.view, weights=adjustment.kept.astype(float), minlength=n_views)
    return np.sqrt(sums / np.maximum(counts, 1))


def _adjust_with_outlier_rejection(
    observations: list[ViewObservation],
    camera: CameraModel,
    mount: str,
    x0: NDArray[Any],
    y0: NDArray[Any],
    rejected: list[dict[str, str]],
    options: _Options,
) -> tuple[Adjustment, list[ViewObservation]]:
    """Adjust, then drop the worst view while it is an outlier, re-adjusting each time.

    A view is an outlier when its corners' RMS is far above the other views' (a bad detection), or
    when the adjustment had to move its robot pose far more than the robot's repeatability (a wrong
    or stale TCP reading: the corners alone would hide it, as the pose correction absorbs it).
    """
    while True:
        corners = _corners(observations)
        sigma_px = pixel_sigma(observations)
        tcp = [o.tcp_in_base for o in observations]
        try:
            joints = [o.joints_rad for o in observations]
            robot = RobotKinematics(np.asarray(tcp), joints=joints) if options.robot_model else None
        except ValueError as error:
            raise CalibrationError(f"robot model irb4600: {error}") from None
        adjustment = adjust(
            x0, y0, tcp, mount, corners, camera, sigma_px, options.robot_sigma, options.intrinsics_sigma, robot=robot
        )
        rms = _per_view_rms(adjustment, corners, len(observations))
        counts = np.bincount(corners.view, minlength=len(observations)).astype(float)
        kept_counts = np.bincount(corners.view, weights=adjustment.kept.astype(float), minlength=len(observations))
        kept_share = np.asarray(kept_counts / np.maximum(counts, 1.0), float)
        lost = int(np.argmin(kept_share))
        if kept_share[lost] < MIN_KEPT_SHARE and len(observations) > MIN_VIEWS:
            o = observations[lost]
            position, angle = view_differences(
                adjustment.x,
                adjustment.y,
                motions_of([o], mount),
                [pnp(o.detection, adjustment.camera)[0]],
            )
            reason = (
                f"gross error: {int(counts[lost] - kept_counts[lost])} of {int(counts[lost])} "
                f"corners off the adjustment; its robot pose and image disagree by {position[0] * 1000:.1f} mm / "
                f"{angle[0] * 1000:.1f} mrad (a wrong or swapped TCP reading?)"
            )
            log.warning("%s: %s; view dropped", o.image, reason)
            rejected.append({"image": o.image, "stage": "adjustment", "reason": reason})
            observations = observations[:lost] + observations[lost + 1 :]
            x0, y0 = adjustment.x, adjustment.y
            continue
        moves = adjustment.robot_normalised
        pixel_limit = max(OUTLIER_FLOOR_PX, OUTLIER_FACTOR * float(np.median(rms)))
        robot_limit = max(ROBOT_OUTLIER_FLOOR, OUTLIER_FACTOR * float(np.median(moves)))
        excess = np.maximum(rms / pixel_limit, moves / robot_limit)
        worst = int(np.argmax(excess))
        if excess[worst] <= 1.0 or len(observations) <= MIN_VIEWS:
            if excess[worst] > 1.0:
                log.warning("view %s is an outlier but too few views remain to drop it", observations[worst].image)
            return adjustment, observations
        if rms[worst] > pixel_limit:
            reason = f"gross error: residual RMS {rms[worst]:.2f} px > {pixel_limit:.2f} px"
        else:
            moved = adjustment.robot_corrections[worst]
            reason = (
                f"gross error in the robot pose: the views need it moved by {np.linalg.norm(moved[3:]) * 1000:.2f} mm "
                f"and {np.linalg.norm(moved[:3]) * 1000:.2f} mrad, {moves[worst]:.1f} x the robot's pose sigma"
            )
        log.warning("%s: %s; view dropped", observations[worst].image, reason)
        rejected.append({"image": observations[worst].image, "stage": "adjustment", "reason": reason})
        observations = observations[:worst] + observations[worst + 1 :]
        x0, y0 = adjustment.x, adjustment.y


def pixel_sigma(observations: list[ViewObservation], floor_px: float = 0.02) -> float:
    """Corner noise per image coordinate, pooled from the views' own PnP residuals (6 unknowns each)."""
    corners = np.array([len(o.detection.ids) for o in observations])
    squared = np.array([o.pnp_rms_px**2 for o in observations]) * corners
    dof = max(1, 2 * corners.sum() - 6 * len(observations))
    return max(floor_px, float(np.sqrt(squared.sum() / dof)))


def _view_report(
    observations: list[ViewObservation],
    mount: str,
    x: NDArray[Any],
    y: NDArray[Any],
    rms: NDArray[Any] | None,
    robot_corrections: NDArray[Any] | None = None,
    camera: CameraModel | None = None,
    corners_rejected: NDArray[Any] | None = None,
) -> list[dict[str, Any]]:
    """Per view: corners, fits and the PnP difference (PnP with the adjusted intrinsics when given)."""
    poses = [o.target_in_camera if camera is None else pnp(o.detection, camera)[0] for o in observations]
    position, angle = view_differences(x, y, motions_of(observations, mount), poses)
    views = []
    for i, o in enumerate(observations):
        views.append(
            {
                "image": o.image,
                "corners": int(len(o.detection.ids)),
                "pnp_rms_px": o.pnp_rms_px,
                "rms_px": None if rms is None else float(rms[i]),
                "pnp_position_diff_mm": float(position[i] * 1000),
                "pnp_orientation_diff_mrad": float(angle[i] * 1000),
            }
        )
        if corners_rejected is not None:
            views[-1]["corners_rejected"] = int(corners_rejected[i])
        if robot_corrections is not None:
            views[-1]["robot_correction_mm"] = float(np.linalg.norm(robot_corrections[i, 3:]) * 1000)
            views[-1]["robot_correction_mrad"] = float(np.linalg.norm(robot_corrections[i, :3]) * 1000)
    return views


def _result(
    observations: list[ViewObservation],
    mount: str,
    method: str,
    adjustment: Adjustment,
    closed_form_x: NDArray[Any],
    rejected: list[dict[str, str]],
    warnings: list[str],
    compute_s: float,
    robot_accuracy: tuple[float, float] | None,
) -> CalibrationResult:
    corners = _corners(observations)
    rms = _per_view_rms(adjustment, corners, len(observations))
    covariance = adjustment.covariance[:12, :12].copy()
    order = [3, 4, 5, 0, 1, 2]  # X's parameters as tx ty tz rx ry rz
    parts = {name: part[order] for name, part in adjustment.variance_parts.items()}
    dof = dict(adjustment.variance_dof)
    if robot_accuracy is not None:
        constant = constant_robot_error(adjustment.x, robot_accuracy)
        covariance[:6, :6] += constant
        parts["robot_accuracy"], dof["robot_accuracy"] = np.diag(constant)[order], np.inf
    sigma = np.sqrt(np.clip(np.diag(covariance), 0, None))
    kept = adjustment.residuals_px[adjustment.kept]
    total_rms = float(np.sqrt(np.mean(np.sum(kept**2, axis=1))))
    intrinsics_sd = np.sqrt(np.clip(np.diag(adjustment.covariance)[12 : 12 + len(adjustment.intrinsics)], 0, None))
    counts = np.bincount(corners.view, weights=(~adjustment.kept).astype(float), minlength=len(observations))
    counts += np.array([o.corners_dropped for o in observations])
    dropped_ids = {
        o.image: o.detection.ids[~adjustment.kept[corners.view == i]].tolist() for i, o in enumerate(observations)
    }
    return CalibrationResult(
        mount=mount,
        camera_transform=adjustment.x,
        target_transform=adjustment.y,
        method=method,
        refined=True,
        views_used=len(observations),
        rejected=rejected,
        reprojection_rms_px=total_rms,
        sigma_translation_m=sigma[3:6],
        sigma_rotation_rad=sigma[0:3],
        sigma_target_translation_m=sigma[9:12],
        sigma_target_rotation_rad=sigma[6:9],
        closed_form_camera_transform=closed_form_x,
        views=_view_report(
            observations,
            mount,
            adjustment.x,
            adjustment.y,
            rms,
            adjustment.robot_corrections,
            adjustment.camera,
            counts,
        ),
        warnings=warnings,
        compute_s=compute_s,
        camera=adjustment.camera,
        intrinsics_sigma={
            name: float(value * adjustment.prior_sigma[name])
            for name, value in zip(adjustment.intrinsics, intrinsics_sd, strict=True)
        },
        noise={
            "pixel_px": float(adjustment.sigma_px),
            "robot_mm": float(adjustment.robot_sigma[0] * 1000),
            "robot_mrad": float(adjustment.robot_sigma[1] * 1000),
            "corners_rejected": int(counts.sum()),
            **(
                {}
                if adjustment.kinematic_sigma is None
                else {
                    "kinematic_length_mm": float(adjustment.kinematic_sigma[0] * 1000),
                    "kinematic_offset_mrad": float(adjustment.kinematic_sigma[1] * 1000),
                }
            ),
        },
        corners_rejected_ids=dropped_ids,
        kinematic_error=adjustment.kinematic_error,
        variance_parts=parts,
        variance_dof=dof,
        tail_factors=adjustment.tail_factors[order],
    )


def constant_robot_error(x: NDArray[Any], accuracy: tuple[float, float]) -> NDArray[Any]:
    """(6, 6) covariance in X's parameters (w about its own axes, v) of a robot error constant over the
    poses: eye-in-hand a flange error E (X's estimate is E X), eye-to-hand a base one (E X too); with
    accuracy (m, rad) per axis of E. No hand-eye data separate it from the mount."""
    jacobian = np.zeros((6, 6))
    jacobian[:3, :3] = x[:3, :3].T  # rotation of E about its axes -> about X's own
    jacobian[3:, :3] = -skew(x[:3, 3])  # E's rotation swings X's origin
    jacobian[3:, 3:] = np.eye(3)
    prior = np.diag([accuracy[1] ** 2] * 3 + [accuracy[0] ** 2] * 3)
    return np.asarray(jacobian @ prior @ jacobian.T, float)


def _result_without_refinement(
    observations: list[ViewObservation],
    camera: CameraModel,
    mount: str,
    method: str,
    x: NDArray[Any],
    y: NDArray[Any],
    rejected: list[dict[str, str]],
    warnings: list[str],
    started: float,
) -> CalibrationResult:
    """The closed form alone; its reprojection RMS is that of the fixed X and Y, sigma unknown (NaN)."""
    inverse_x = invert_transform(x)
    squared = []
    for o, b in zip(observations, motions_of(observations, mount), strict=True):
        t = inverse_x @ b @ y
        error = project(apply_transform(t, o.detection.points_target), camera) - o.detection.pixels
        squared.append(np.sum(error**2, axis=1))
    nan3 = np.full(3, np.nan)
    return CalibrationResult(
        mount=mount,
        camera_transform=x,
        target_transform=y,
        method=method,
        refined=False,
        views_used=len(observations),
        rejected=rejected,
        reprojection_rms_px=float(np.sqrt(np.mean(np.concatenate(squared)))),
        sigma_translation_m=nan3,
        sigma_rotation_rad=nan3,
        sigma_target_translation_m=nan3,
        sigma_target_rotation_rad=nan3,
        closed_form_camera_transform=x,
        views=_view_report(observations, mount, x, y, None),
        warnings=warnings,
        compute_s=time.perf_counter() - started,
    )


def calibrate(
    dataset: CalibrationDataset,
    method: str = "tsai",
    refine: bool = True,
    robot_sigma: tuple[float, float] = (ROBOT_SIGMA_M, ROBOT_SIGMA_RAD),
    refine_intrinsics: bool = True,
    robot_model: bool = False,
    robot_accuracy: tuple[float, float] = ROBOT_ACCURACY,
    intrinsics_prior: dict[str, float] | None = None,
) -> CalibrationResult:
    """Hand-eye calibrate one camera from a calibration dataset (see the module doc for the steps and
    solve for the options)."""
    started = time.perf_counter()
    if method not in METHODS:
        raise CalibrationError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    warnings = []
    if symmetry := symmetry_warning(dataset.target):
        warnings.append(symmetry)
    _require_distinct_views(dataset)
    if robot_model:
        try:
            check_dataset_joints(dataset)
        except ValueError as error:
            raise CalibrationError(f"robot model irb4600: {error}") from None
    observations, rejected = observe(dataset)
    _require_distinct_views(dataset, {o.image for o in observations})
    result = solve(
        observations,
        dataset.camera,
        dataset.mount,
        method,
        refine,
        rejected,
        warnings,
        robot_sigma,
        refine_intrinsics=refine_intrinsics,
        robot_model=robot_model,
        robot_accuracy=robot_accuracy,
        intrinsics_prior=intrinsics_prior,
    )
    if refine:
        _require_the_robots_scale(dataset, observations, result)
    result.compute_s = time.perf_counter() - started
    return result


def robot_scale(observations: list[ViewObservation], result: CalibrationResult) -> tuple[float, float]:
    """The factor the views' PnP translations need to agree with the robot's (metric) translations:
    least squares over every used view of the rigid chain's translation with the calibration's
    rotations, the two transforms' translations and the factor unknown (eye-in-hand target_in_base =
    F_i X T_i, eye-to-hand camera_in_base = F_i Z T_i^-1). About 1 when target.json's size is the
    printed one; a wrong size scales every PnP translation by the ratio (a focal length 0.5 % off moves
    it by no more; PnP with the adjusted intrinsics), and its standard deviation from the fit's residuals."""
    used = {v["image"] for v in result.views}
    rows, rhs = [], []
    for o in observations:
        if o.image not in used:
            continue
        rotation_f, position_f = o.tcp_in_base[:3, :3], o.tcp_in_base[:3, 3]
        target_in_camera = o.target_in_camera if result.camera is None else pnp(o.detection, result.camera)[0]
        t = target_in_camera[:3, 3]
        if result.mount == "eye_in_hand":  # p_Y - R_F p_X - s R_F R_X t = p_F
            scaled = -rotation_f @ result.camera_transform[:3, :3] @ t
        else:  # p_C - R_F p_Z + s R_F R_Z R_T^T t = p_F
            scaled = rotation_f @ result.target_transform[:3, :3] @ target_in_camera[:3, :3].T @ t
        rows.append(np.column_stack([np.eye(3), -rotation_f, scaled]))
        rhs.append(position_f)
    design, observed = np.vstack(rows), np.concatenate(rhs)
    solution = np.linalg.lstsq(design, observed, rcond=None)[0]
    residual = design @ solution - observed
    variance = float(residual @ residual) / max(1, len(observed) - 7)
    sd = float(np.sqrt(variance * np.linalg.inv(design.T @ design)[6, 6]))
    return float(solution[6]), sd


def _require_the_robots_scale(
    dataset: CalibrationDataset, observations: list[ViewObservation], result: CalibrationResult
) -> None:
    """target.json's size against the robot's translations (hostile6 F5: spacing_m 0.020 for the
    printed 0.0254 calibrated with exit 0, the camera 165 mm off)."""
    scale, sd = robot_scale(observations, result)
    if abs(scale - 1.0) <= max(SCALE_DISAGREE, 3.0 * sd):
        return
    field_name = "spacing_m" if dataset.target.kind.startswith("circle_grid") else "square_m"
    size = dataset.target.square_m
    raise CalibrationError(
        f"{dataset.folder / 'target.json'}: {field_name} {size:g} m disagrees with the robot's translations, "
        f"which put the target's features {size * scale:.4g} m apart ({(scale - 1) * 100:+.0f} % +- {sd * 100:.0f}): "
        "check the printed target's size (a print scaled by the printer?) and that poses.json's pos_mm are millimetres"
    )
