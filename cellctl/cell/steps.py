"""The recipe steps: the method composed with the robot and cameras, one function per action.

Each step is `step(ctx, params)` (cellctl.cell.runner.StepContext, the action's params dataclass
from cellctl.cell.params; cellctl.cell.recipe.ACTIONS pairs them). Steps move and capture through
ctx (checkpoints), write every raw capture with its pose into the session before processing it, and
write results after, atomically. What a step hands to later steps goes into ctx.data:

    camera_in_tcp   {camera: 4x4}     the calibration this session uses (calibration/CAM.json), flange cameras
    camera_in_base  {camera: 4x4}     the same for cameras fixed in the cell (eye_to_hand)
    points          {(step, capture): (N, 3) camera-frame grid points}  (extraction cache)
    coarse, fused   ReconstructionResult of the coarse and refined steps
    coarse_surface, fine_surface   cellctl.formats.Surface
    refined_views   [cellctl.planning.views.PlannedView] in travel order (joints, detours)
    camera_models   {camera: CameraModel as the device reports it}
    spray_path      cellctl.planning.spray_types.SprayPath

Timings go to session.json "timings": compute.* (method time, what compute_s sums), robot.motion_s
(robot time, from the controller where it reports it), acquire.* (camera time).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellctl.cell.params import (
    AsBuiltParams,
    CalibrateParams,
    FusionParams,
    HomeParams,
    NoParams,
    ScanParams,
    SphereParams,
    SprayParams,
    SurfaceParams,
    TouchUpParams,
    ViewsParams,
)
from cellctl.cell.runner import StepContext
from cellctl.errors import CellctlError, ConfigError, RobotError

if TYPE_CHECKING:
    from collections.abc import Callable

    from cellctl.formats import CameraModel, Capture, PoseSet, Surface, TargetSpec
    from cellctl.planning.collision import CollisionModel
    from cellctl.planning.views import PlannedView
    from cellctl.reconstruction import ReconstructionResult
    from cellctl.reconstruction.georeference import CameraMount

log = logging.getLogger(__name__)

HELIOS_FRAME_S = 1.0 / 30.0  # the Helios delivers 30 frames per second (acquisition time model)


class MethodError(CellctlError):
    """A method step could not produce its result (too few grid points, no surface, no path)."""


# ---------------------------------------------------------------- motion helpers


def move_to_tcp(ctx: StepContext, tcp_in_base: NDArray[Any], speed_mm_s: float | None = None) -> None:
    """Joint move to a flange pose (inverse kinematics nearest to the current joints)."""
    from cellctl import kinematics

    joints = kinematics.ik_nearest(tcp_in_base, ctx.robot.joints())
    if joints is None:
        x, y, z = np.asarray(tcp_in_base)[:3, 3]
        raise RobotError(f"pose ({x:.3f}, {y:.3f}, {z:.3f}) m is out of the robot's reach (no IK solution in limits)")
    ctx.move_joint(joints, speed_mm_s)


def home(ctx: StepContext, params: HomeParams) -> None:
    ctx.robot.set_tool(np.eye(4))
    ctx.move_joint(np.radians(ctx.config.robot.home_joints_deg), params.speed_mm_s)


# ---------------------------------------------------------------- scanning


def _fixed(ctx: StepContext, camera: str) -> bool:
    """A camera fixed in the cell (eye_to_hand): it captures from where it stands, the robot does not move it."""
    return ctx.config.camera(camera).mount == "eye_to_hand"


def _camera_in_tcp(ctx: StepContext, camera: str) -> NDArray[np.float64]:
    if _fixed(ctx, camera):
        raise ConfigError(f"cameras: {camera} is mounted eye_to_hand; this step plans the poses of flange cameras")
    return np.asarray(ctx.data["camera_in_tcp"][camera], float)


def _mount(ctx: StepContext, camera: str) -> CameraMount:
    """The camera's session calibration as a CameraMount: camera_in_base for a camera fixed in the
    cell, camera_in_tcp for one on the flange."""
    from cellctl.reconstruction.georeference import CameraMount

    if _fixed(ctx, camera):
        return CameraMount("eye_to_hand", np.asarray(ctx.data["camera_in_base"][camera], float))
    return CameraMount("eye_in_hand", np.asarray(ctx.data["camera_in_tcp"][camera], float))


def _camera_in_base(ctx: StepContext, camera: str, tcp_in_base: NDArray[Any]) -> NDArray[np.float64]:
    """Where the camera was for a capture with the flange at tcp_in_base (its session calibration)."""
    return _mount(ctx, camera).camera_in_base(tcp_in_base)


def _capture_at(
    ctx: StepContext, step: str, index: int, camera_name: str, frames: int
) -> tuple[Capture, NDArray[np.float64]]:
    """Capture one camera where the robot stands: (capture, tcp_in_base). The capture folder is written
    before it is returned, so before any processing."""
    from cellctl.formats import Capture, CapturePose, write_capture

    tcp_in_base = ctx.robot.tcp_pose()  # CRobT, as the controller reports it
    joints = ctx.robot.joints()  # CJointT: the pose does not say which inverse-kinematics branch the arm is in
    started = time.perf_counter()
    frame = ctx.capture(camera_name, frames)
    ctx.add_timing("acquire.wall_s", time.perf_counter() - started)
    # frames_averaged of the config is accumulated on the device (devices.py); `frames` more in the driver
    from cellctl.cell.devices import device_accumulation

    accumulated = device_accumulation(ctx.config.camera(camera_name)) * frames
    ctx.add_timing("acquire.camera_s", accumulated * HELIOS_FRAME_S)
    # the lens's optics as the calibrate step measured them (cellctl optics' keys), the config's keys
    # overriding them, so every later extraction of the capture undoes them
    from cellctl.cell.devices import lens_optics, measured_distance_error

    measured = ctx.data.get("optics", {}).get(camera_name, {})
    optics = lens_optics(ctx.config.camera(camera_name), measured)
    camera = dataclasses.replace(
        frame.camera,
        frames_averaged=accumulated,
        temperature_c=_temperature(ctx, camera_name),
        stray_share=optics.get("stray_share"),
        psf_sigma_px=optics.get("psf_sigma_px"),
        halo_sigma_px=optics.get("halo_sigma_px"),
        distance_error=measured_distance_error(measured, f"optics of {camera_name}"),
    )
    pose = CapturePose(camera_name, tcp_in_base, np.asarray(joints, float))
    capture = Capture(f"{index:03d}", frame.depth_m, camera, frame.intensity, pose)
    write_capture(ctx.session.capture_folder(step, index), capture)
    if ctx.recorder is not None:
        camera_in_base = _camera_in_base(ctx, camera_name, tcp_in_base)
        ctx.recorder.log_capture(camera_name, camera, camera_in_base, frame.depth_m)  # with its temperature
    return capture, tcp_in_base


def _temperature(ctx: StepContext, camera_name: str) -> float | None:
    """The camera's temperature for camera.json, where it reports one (best effort)."""
    try:
        value = ctx.cameras[camera_name].temperature_c()
    except Exception:  # a temperature is metadata: never a reason to fail a capture
        return None
    return float(value) if value is not None else None


def _wait_until_warm(ctx: StepContext, camera_name: str) -> None:
    """The configured warm-up check (cellctl.cell.warmup) before a camera scans; none when not configured."""
    from cellctl.cell.warmup import wait_until_warm

    config = ctx.config.camera(camera_name)
    if config.warmup_max_rate_c_per_min is None:
        return
    camera = ctx.cameras[camera_name]
    with ctx.timed("acquire.warm_up"):
        warm = wait_until_warm(
            camera_name,
            camera.temperature_c,
            config.warmup_max_rate_c_per_min,
            config.warmup_sample_s,
            config.warmup_timeout_s,
            ctx.checkpoint,
        )
    rate = f"{warm.rate_c_per_min:+.2f} degC/min"
    ctx.log(f"{camera_name} warm: {warm.temperature_c:.1f} degC, {rate} after {warm.waited_s:.0f} s")


def _extract(ctx: StepContext, step: str, capture: Capture) -> NDArray[np.float64]:
    from cellctl.reconstruction.session import capture_grid

    mesh = ctx.config.mesh
    with ctx.timed("compute.extract"):
        grid = capture_grid(capture, mesh.pitch_m, mesh.bar_diameter_m)
    ctx.data.setdefault("points", {})[(step, capture.name)] = grid  # with its sigmas, which fusion uses
    return np.asarray(grid.points_m, float).reshape(-1, 3)


def visit(
    ctx: StepContext,
    step: str,
    views: list[PlannedView],
    camera_names: list[str],
    frames: int,
    on_capture: Callable[[PlannedView | None, Capture, NDArray[np.float64]], None],
    first_index: int = 0,
) -> int:
    """The capture loop of every scan (scan, the as-built scan, the sphere validation): each camera
    warm (the configured check), then a camera fixed in the cell (eye_to_hand) captures once, first,
    from where it stands, and the robot visits the views (PlannedView: joints, optional detour, else
    the flange pose by inverse kinematics) where every flange camera captures. Each capture is written
    (captures/STEP/NNN, numbered from first_index) before on_capture(view or None, capture,
    camera_in_base) processes it, camera_in_base from the camera's session calibration (CameraMount).
    Returns the number of captures."""
    for camera_name in camera_names:
        _wait_until_warm(ctx, camera_name)
    ctx.robot.set_tool(np.eye(4))
    index = first_index
    fixed = [name for name in camera_names if _fixed(ctx, name)]
    moving = [name for name in camera_names if name not in fixed]
    tour: list[tuple[PlannedView | None, list[str]]] = [(None, fixed)] if fixed else []
    for number, (view, cameras) in enumerate(tour + [(view, moving) for view in views if moving]):
        ctx.checkpoint(number / max(len(views) + len(tour), 1))
        if view is not None:
            for via in view.via_joints:
                ctx.move_joint(via)
            if view.joints is not None:
                ctx.move_joint(view.joints)
            else:
                move_to_tcp(ctx, view.tcp_in_base)
        for camera_name in cameras:
            capture, tcp_in_base = _capture_at(ctx, step, index, camera_name, frames)
            index += 1
            on_capture(view, capture, _camera_in_base(ctx, camera_name, tcp_in_base))
    return index - first_index


def scan(
    ctx: StepContext, step: str, views: list[PlannedView], camera_names: list[str], frames: int, first_index: int = 0
) -> int:
    """Visit planned views and capture (visit: a fixed camera once where it stands, flange cameras at
    every view); each capture is extracted and its grid points georeferenced. Returns the number of captures."""
    from cellctl.geometry import apply_transform

    detections: list[NDArray[np.float64]] = []

    def extract(view: PlannedView | None, capture: Capture, camera_in_base: NDArray[np.float64]) -> None:
        points = _extract(ctx, step, capture)
        if len(points):
            detections.append(apply_transform(camera_in_base, points))
        where = view.name if view is not None else "where it stands"
        camera = capture.pose.camera if capture.pose is not None else "?"
        log.info("%s %s (%s): %d grid points", step, where, camera, len(points))

    count = visit(ctx, step, views, camera_names, frames, extract, first_index)
    if ctx.recorder is not None and detections:
        ctx.recorder.log_grid_points(f"{step}/detections", np.concatenate(detections))
    ctx.log(f"{step} scan: {count} captures, {sum(len(d) for d in detections)} detections")
    return count


def _frames(params: ScanParams | SphereParams) -> int:
    return params.frames_averaged or 1


def _cameras(ctx: StepContext, params: ScanParams) -> list[str]:
    names = list(params.cameras) if params.cameras else list(ctx.cameras)
    for name in names:
        if name not in ctx.cameras:
            raise ConfigError(f"recipe names camera {name!r}, which the cell does not have ({', '.join(ctx.cameras)})")
    return names


def _collision_model(ctx: StepContext) -> CollisionModel:
    """The cell's fixed objects, the robot, the nozzle and the cameras (cellctl.planning.collision)."""
    from cellctl.planning.collision import CollisionModel

    return CollisionModel.from_config(ctx.config)


def coarse_scan(ctx: StepContext, params: ScanParams) -> None:
    """The fixed coarse pose set (flange poses), checked for reach and collisions before moving; none
    visited when every camera scanning is fixed in the cell (each captures once where it stands)."""
    from cellctl.formats import read_pose_set
    from cellctl.planning.views import plan_coarse_views

    path = ctx.config.resolve(params.poses or ctx.config.scan.coarse_poses)
    pose_set = read_pose_set(path)
    names = _cameras(ctx, params)
    if all(_fixed(ctx, name) for name in names):  # no camera the robot carries: nothing to move for
        ctx.log(f"coarse scan: {', '.join(names)} fixed in the cell (eye_to_hand): no coarse pose visited")
        ctx.session.set_results(coarse_poses=0, coarse_pose_file=str(path))
        scan(ctx, "coarse", [], names, _frames(params))
        return
    with ctx.timed("compute.plan_coarse"):
        planned = plan_coarse_views(
            pose_set, _collision_model(ctx), ctx.config.spray.clearance_m, start_joints=ctx.robot.joints()
        )
    usable = [view for view in planned if view.ok]
    for view in planned:
        if not view.ok:
            ctx.log(f"coarse pose {view.name} left out: {view.problem}", "WARNING")
    if not usable:
        raise MethodError(f"{path}: no coarse pose is reachable and collision-free")
    ctx.session.set_results(coarse_poses=len(usable), coarse_pose_file=str(path))
    scan(ctx, "coarse", usable, names, _frames(params))


def refined_scan(ctx: StepContext, params: ScanParams) -> None:
    views = ctx.data.get("refined_views")
    if not views:
        raise MethodError("refined scan: no refined views planned (the refined_views step must come first)")
    names = _cameras(ctx, params)
    owners = ctx.data.get("refined_view_cameras")
    if not owners:
        scan(ctx, "refined", views, names, _frames(params))
        return
    # cameras fixed in the cell capture once where they stand; then each flange camera visits the views
    # planned for its own mount, and only it captures there
    fixed = [name for name in names if _fixed(ctx, name)]
    index = scan(ctx, "refined", [], fixed, _frames(params)) if fixed else 0
    for name in dict.fromkeys(owners):
        if name in names:
            own = [view for view, owner in zip(views, owners, strict=True) if owner == name]
            index += scan(ctx, "refined", own, [name], _frames(params), first_index=index)


# ---------------------------------------------------------------- reconstruction


def _extracted_points(ctx: StepContext, step: str) -> dict[str, Any]:
    """The camera-frame grid points this session already extracted for a step, by capture folder name
    (reconstruct_session's points_by_capture: those depth images are not decoded again)."""
    return {name: points for (of_step, name), points in ctx.data.get("points", {}).items() if of_step == step}


def _reconstruct(ctx: StepContext, step: str, radius_m: float, min_neighbours: int) -> ReconstructionResult:
    from functools import partial

    from cellctl.reconstruction import reconstruct_session
    from cellctl.reconstruction.session import capture_grid

    config = ctx.config
    ctx.checkpoint()
    with ctx.timed(f"compute.reconstruct_{step}"):
        result = reconstruct_session(
            ctx.session.folder,
            pitch_m=config.mesh.pitch_m,
            step=step,
            extract=partial(capture_grid, bar_diameter_m=config.mesh.bar_diameter_m),  # captures not extracted yet
            points_by_capture=_extracted_points(ctx, step),
            layer_thickness_m=config.spray.layer_thickness_m,
            bar_diameter_m=config.mesh.bar_diameter_m if config.spray.subtract_rebar_volume else None,
            radius_m=radius_m,
            min_neighbours=min_neighbours,
        )
    ctx.checkpoint()
    for name, reason in result.rejected.items():
        ctx.log(f"{name}: left out of fusion: {reason}", "WARNING")
    if ctx.recorder is not None:
        ctx.recorder.log_grid_points(step, result.grid_points_m, result.counts)
    return result


def _surface_of(ctx: StepContext, result: ReconstructionResult, name: str) -> Surface:
    from cellctl.formats import read_surface

    if result.surface is None:
        raise MethodError(
            f"{name} surface: only {len(result.grid_points_m)} grid points fused from {len(result.views)} views; "
            "too few for a surface (is the mesh in view of the scan poses?)"
        )
    surface = read_surface(result.surface)
    if ctx.recorder is not None:
        ctx.recorder.log_surface(name, surface.vertices, surface.triangles, surface.normals)
    return surface


def coarse_surface(ctx: StepContext, params: SurfaceParams) -> None:
    scan_config = ctx.config.scan
    result = _reconstruct(ctx, params.source, scan_config.fusion_radius_m, scan_config.min_neighbours)
    ctx.data["coarse"] = result
    ctx.data["coarse_surface"] = _surface_of(ctx, result, "coarse")
    ctx.session.set_results(coarse_grid_points=len(result.grid_points_m), coarse_area_m2=result.area_m2)
    ctx.log(f"coarse surface: {len(result.grid_points_m)} grid points, {result.area_m2:.3f} m²")


def refined_views(ctx: StepContext, params: ViewsParams) -> None:
    """Views over the coarse surface at the standoff with the overlap asked; with several cameras, each
    camera's from its own mount over its strip of the surface (cellctl.planning.camera_strips)."""
    from cellctl.planning.camera_strips import split_surface
    from cellctl.planning.views import DEFAULT_CAMERA, plan_refined_views

    surface = ctx.data.get("coarse_surface")
    if surface is None:
        raise MethodError("refined views: no coarse surface (the coarse_surface step must come first)")
    config = ctx.config
    standoff = params.standoff_m or config.scan.refined_standoff_m
    overlap = params.overlap if params.overlap is not None else config.scan.refined_overlap
    names = [name for name in ctx.cameras if not _fixed(ctx, name)]  # a fixed camera sees from where it stands
    if not names:
        raise MethodError("refined views: every camera is fixed in the cell (eye_to_hand); none to move over the mesh")
    strips = split_surface(surface, len(names))  # one camera: the whole surface, as before
    views: list[PlannedView] = []
    owners: list[str] = []
    rejected = 0
    estimate_s = 0.0
    start = ctx.robot.joints()
    for camera_name, strip in zip(names, strips, strict=True):
        camera = ctx.data.get("camera_models", {}).get(camera_name) or DEFAULT_CAMERA
        ctx.checkpoint()
        with ctx.timed("compute.plan_views"):
            plan = plan_refined_views(
                strip,
                _camera_in_tcp(ctx, camera_name),  # each camera's views from its own mount
                standoff_m=standoff,
                overlap=overlap,
                camera_model=camera,
                model=_collision_model(ctx),
                clearance_m=config.spray.clearance_m,
                start_joints=start,
            )
        ctx.checkpoint()
        for view in plan.rejected:
            ctx.log(f"refined view {view.name} ({camera_name}) left out: {view.problem}", "WARNING")
        for problem in plan.motion_problems:
            ctx.log(f"refined scan ({camera_name}): {problem}", "WARNING")
        views += plan.views
        owners += [camera_name] * len(plan.views)
        rejected += len(plan.rejected)
        estimate_s += plan.scan_time_s
        last = next((view.joints for view in reversed(plan.views) if view.joints is not None), None)
        start = last if last is not None else start  # the next camera's tour starts where this one ends
    if not views:
        raise MethodError("refined views: no reachable, collision-free view of the coarse surface")
    ctx.data["refined_views"] = views
    if len(names) > 1:
        ctx.data["refined_view_cameras"] = owners
    ctx.session.set_results(
        refined_views=len(views), refined_views_rejected=rejected, refined_scan_estimate_s=estimate_s
    )
    if ctx.recorder is not None:
        ctx.recorder.log_views([view.camera_in_base for view in views])
    per_camera = ", ".join(f"{owners.count(name)} {name}" for name in names) if len(names) > 1 else f"{len(views)}"
    ctx.log(f"refined views: {per_camera} views at {standoff:.2f} m, overlap {overlap:.0%}")


def fusion(ctx: StepContext, params: FusionParams) -> None:
    scan_config = ctx.config.scan
    radius = params.radius_m or scan_config.fusion_radius_m
    neighbours = params.min_neighbours if params.min_neighbours is not None else scan_config.min_neighbours
    result = _reconstruct(ctx, "refined", radius, neighbours)
    ctx.data["fused"] = result
    ctx.session.set_results(
        grid_points=len(result.grid_points_m),
        views_used=len(result.views) - len(result.rejected),
        views_rejected=len(result.rejected),
    )
    ctx.log(f"fusion: {len(result.grid_points_m)} grid points from {len(result.views)} views")


def fine_surface(ctx: StepContext, params: NoParams) -> None:
    result = ctx.data.get("fused")
    if result is None:
        raise MethodError("fine surface: nothing fused (the fusion step must come first)")
    ctx.data["fine_surface"] = _surface_of(ctx, result, "fine")
    ctx.session.set_results(surface=str(result.surface), surface_method=result.surface_method)


def area_volume(ctx: StepContext, params: NoParams) -> None:
    result = ctx.data.get("fused")
    if result is None or ctx.data.get("fine_surface") is None:
        raise MethodError("area and volume: no fine surface (the fine_surface step must come first)")
    ctx.session.set_results(area_m2=result.area_m2, volume_m3=result.volume_m3)
    ctx.log(f"area {result.area_m2:.3f} m², concrete {result.volume_m3 * 1000:.1f} l")


def spray_path(ctx: StepContext, params: NoParams) -> None:
    from cellctl.cell.spray_export import write_spray_files
    from cellctl.planning.spray_path import plan_spray_path

    surface = ctx.data.get("fine_surface")
    if surface is None:
        raise MethodError("spray path: no fine surface (the fine_surface step must come first)")
    config = ctx.config
    ctx.checkpoint()
    start_joints = np.asarray(ctx.robot.joints(), float)
    with ctx.timed("compute.plan_spray"):
        path = plan_spray_path(surface, config.spray, _collision_model(ctx), start_joints=start_joints)
    ctx.checkpoint()
    if not path.poses:
        raise MethodError("spray path: no pose of the path is reachable and collision-free")
    for part in path.unsprayable:
        ctx.log(f"not sprayable: {part.describe()}", "WARNING")
    write_spray_files(ctx.session.folder / "spray_path.json", path, config.spray)  # .json, .csv, .mod
    ctx.data["spray_path"] = path
    ctx.session.set_results(
        spray_poses=len(path.poses),
        spray_path_length_m=path.spray_length_m,
        spray_duration_s=path.duration_s,
        min_clearance_m=path.min_clearance_m,
        unsprayable=[part.describe() for part in path.unsprayable],
        spray_start_joints_rad=start_joints.tolist(),  # what the plan started from (replay uses it)
    )
    if ctx.recorder is not None:
        ctx.recorder.log_spray_path([p.nozzle_in_base for p in path.poses])
    ctx.log(f"spray path: {len(path.poses)} poses, min clearance {path.min_clearance_m * 1000:.0f} mm")


# ---------------------------------------------------------------- spraying


def spray(ctx: StepContext, params: SprayParams) -> None:
    """Run a spray path on the robot as one blended path with the nozzle switched on it (spray_step.py)."""
    from cellctl.cell.spray_step import spray as run_spray

    run_spray(ctx, params.path)


def asbuilt_scan(ctx: StepContext, params: AsBuiltParams) -> None:
    """Scan the sprayed surface and measure its thickness map on the bare fine surface (asbuilt_step.py)."""
    from cellctl.cell.asbuilt_step import asbuilt_scan as run_asbuilt_scan

    run_asbuilt_scan(ctx, params)


def touch_up(ctx: StepContext, params: TouchUpParams) -> None:
    """Spray again where the measured layer lacks material, as the spray step does (asbuilt_step.py)."""
    from cellctl.cell.asbuilt_step import touch_up as run_touch_up

    run_touch_up(ctx, params)


# ---------------------------------------------------------------- calibration and validation


def calibrate(ctx: StepContext, params: CalibrateParams) -> None:
    """Hand-eye calibrate each camera from generated (or given) poses: a flange camera around the target
    (target_in_base), a camera fixed in the cell with the target held by the flange shown to it."""
    from cellctl.calibration import calibrate as solve_calibration
    from cellctl.calibration import generate_calibration_poses
    from cellctl.calibration.poses import board_outline
    from cellctl.formats import (
        TargetSpec,
        read_calibration_dataset,
        read_pose_set,
        write_calibration_dataset,
        write_json,
    )
    from cellctl.planning.collision import joint_moves_clear

    target = TargetSpec.from_dict(params.target.to_dict(), Path("recipe: calibrate.params.target"))
    target_in_base = (params.target_in_base or ctx.config.mesh.work_area_in_base).matrix
    names = [params.camera] if params.camera else list(ctx.cameras)
    results = {}
    for camera_index, name in enumerate(names):
        if name not in ctx.cameras:
            raise ConfigError(f"recipe names camera {name!r}, which the cell does not have ({', '.join(ctx.cameras)})")
        mount = ctx.config.camera(name).mount
        # the joint moves to a generated pose from where the robot stands, spray.clearance_m clear of the
        # cell; the optics views continue the tour where the hand-eye poses end
        moves = joint_moves_clear(_collision_model(ctx), ctx.config.spray.clearance_m, ctx.robot.joints())
        if params.poses:
            pose_set = read_pose_set(ctx.config.resolve(params.poses))
        elif mount == "eye_to_hand":
            with ctx.timed("compute.plan_calibration_poses"):
                pose_set = _eye_to_hand_poses(ctx, params, name, camera_index, target)
        else:
            nominal = _camera_in_tcp(ctx, name)
            with ctx.timed("compute.plan_calibration_poses"):
                pose_set = generate_calibration_poses(
                    target_in_base,
                    params.count,
                    radius_m=params.distance_m,
                    seed=camera_index,
                    camera_in_tcp=nominal,
                    camera=ctx.cameras[name].model,  # the whole board in view of this camera at every pose
                    points_in_target=board_outline(target, params.placement_margin_m),
                    reachable=moves,
                    distance_spread=params.distance_spread,
                )
        optics_poses: tuple[NDArray[Any], ...] = ()
        if mount != "eye_to_hand" and target.kind == "checkerboard" and params.optics_distances_m:
            if params.poses:  # an operator's vetted pose set: no generated moves near the board
                ctx.log(f"optics {name}: no optics views with a given pose set (calibrate.params.poses)")
            else:
                optics_poses = _optics_poses(ctx, params, name, camera_index, target, target_in_base, moves)
        total = len(pose_set) + len(optics_poses)
        ctx.robot.set_tool(np.eye(4))
        images: list[tuple[str, NDArray[Any], NDArray[Any]]] = []
        joints: list[NDArray[Any] | None] = []  # the controller's joints at each (poses.json joints_deg)
        camera_model: CameraModel | None = None
        board_captures: list[Capture] = []
        for index, tcp in enumerate(pose_set.tcp_in_base):
            ctx.checkpoint(index / total)
            move_to_tcp(ctx, tcp)
            capture, tcp_in_base = _capture_at(ctx, f"calibration_{name}", index, name, params.frames_averaged)
            camera_model = capture.camera
            board_captures.append(capture)
            assert capture.intensity is not None  # a Frame always carries its intensity image
            images.append((f"pose_{index:02d}.png", capture.intensity, tcp_in_base))
            joints.append(capture.pose.joints_rad if capture.pose is not None else None)
        for index, tcp in enumerate(optics_poses):  # the distance error's views, not the solve's
            ctx.checkpoint((len(pose_set) + index) / total)
            move_to_tcp(ctx, tcp)
            board_captures.append(_capture_at(ctx, f"optics_{name}", index, name, params.frames_averaged)[0])
        optics = _measure_optics(ctx, name, board_captures, target)
        assert camera_model is not None  # a pose set is never empty (read_pose_set, generate_calibration_poses)
        dataset_dir = ctx.session.path("calibration_datasets", name)
        write_calibration_dataset(dataset_dir, mount, camera_model, target, images, joints)
        with ctx.timed("compute.calibrate"):
            # the cell's robot is an IRB 4600: its kinematic errors are estimated with the mount
            result = solve_calibration(read_calibration_dataset(dataset_dir), params.method, robot_model=True)
        payload = {"camera": name, **result.to_json(), **({"optics": optics} if optics else {})}
        write_json(ctx.session.path("calibration", f"{name}.json"), payload)
        if ctx.store is not None:
            write_json(ctx.store.calibration_dir / f"{name}.json", payload)  # the cell's calibration from now on
        ctx.data.setdefault(result.camera_key, {})[name] = result.camera_transform  # and this session's later steps'
        sigma_mm = float(np.linalg.norm(result.sigma_translation_m)) * 1000
        results[name] = {
            "views_used": result.views_used,
            "reprojection_rms_px": result.reprojection_rms_px,
            "sigma_mm": sigma_mm,
        }
        ctx.log(f"calibration {name}: {result.views_used} views, rms {result.reprojection_rms_px:.2f} px")
    ctx.session.set_results(
        calibration=results, calibration_sigma_mm=max((r["sigma_mm"] for r in results.values()), default=None)
    )


def _eye_to_hand_poses(ctx: StepContext, params: CalibrateParams, name: str, seed: int, target: TargetSpec) -> PoseSet:
    """Flange poses that show the board on the flange (the camera's nominal_target_in_tcp) to the fixed
    camera where it stands (its session calibration), the whole board in view, every pose reachable
    by joint moves in turn from where the robot stands, spray.clearance_m clear of the cell."""
    from cellctl.calibration import generate_eye_to_hand_poses
    from cellctl.calibration.poses import board_outline
    from cellctl.planning.collision import joint_moves_clear

    return generate_eye_to_hand_poses(
        np.asarray(ctx.data["camera_in_base"][name], float),
        ctx.config.camera(name).nominal_target_in_tcp.matrix,
        params.count,
        distance_m=params.distance_m,
        seed=seed,
        camera=ctx.cameras[name].model,
        points_in_target=board_outline(target),
        # the moves there from where the robot stands, clear of the cell (the camera's post and body too)
        reachable=joint_moves_clear(_collision_model(ctx), ctx.config.spray.clearance_m, ctx.robot.joints()),
        distance_spread=params.distance_spread,
    )


def _optics_poses(
    ctx: StepContext,
    params: CalibrateParams,
    name: str,
    seed: int,
    target: TargetSpec,
    target_in_base: NDArray[Any],
    moves: Callable[[NDArray[Any]], bool],
) -> tuple[NDArray[Any], ...]:
    """A flange camera's views of the board at params.optics_distances_m, farthest first (the camera
    comes nearer step by step), for its optics' distance error only: with the hand-eye poses' distances
    the table then spans the distances the cell scans at. A near view sees a central part of the board;
    the nozzle's tip stays spray.clearance_m and the target's placement margin in front of its plane
    (the board is no obstacle of the collision model: poses.in_front_of), and `moves` (the hand-eye
    tour's joint_moves_clear) takes the joint moves there. A distance no pose passes is left out with
    a warning: the hand-eye calibration does not need these views."""
    from cellctl.calibration.poses import generate_optics_poses, in_front_of, optics_view_points

    camera = ctx.cameras[name].model
    keep_m = ctx.config.spray.clearance_m + params.placement_margin_m
    tip_clear = in_front_of(target_in_base, ctx.config.spray.nozzle_in_tcp.matrix[:3, 3], keep_m)
    visible = optics_view_points(target, params.placement_margin_m, camera)
    poses: list[NDArray[Any]] = []
    with ctx.timed("compute.plan_calibration_poses"):
        for index, distance in enumerate(sorted(params.optics_distances_m, reverse=True)):
            try:
                pose_set = generate_optics_poses(
                    target_in_base,
                    (distance,),
                    seed=1000 * seed + index,
                    camera_in_tcp=_camera_in_tcp(ctx, name),
                    camera=camera,
                    visible_points=visible,
                    reachable=lambda tcp: tip_clear(tcp) and moves(tcp),  # the tip first: moves remembers
                )
            except ValueError as error:
                ctx.log(f"calibrate.params.optics_distances_m: {distance:g} m left out ({error})", "WARNING")
                continue
            poses.extend(pose_set.tcp_in_base)
    return tuple(poses)


def _measure_optics(ctx: StepContext, name: str, captures: list[Capture], target: TargetSpec) -> dict[str, Any]:
    """The camera's optics from the calibration step's captures of a checkerboard (cellctl optics), kept
    in ctx.data["optics"] so that every later capture's camera.json carries them; {} where they cannot be
    measured (another target, too few edges), which leaves the config's stray share in use. Whatever
    fails in the optics never costs the hand-eye calibration, which is solved after them."""
    from cellctl.calibration.optics import measure_optics
    from cellctl.errors import CalibrationError

    if target.kind != "checkerboard":
        return {}
    try:
        with ctx.timed("compute.optics"):
            keys = measure_optics(captures, target).camera_keys()
    except CalibrationError as error:
        ctx.log(f"optics {name}: not measured ({error})", "WARNING")
        return {}
    except Exception as error:  # a capture the measurement does not foresee: the calibration goes on
        ctx.log(f"optics {name}: not measured ({type(error).__name__}: {error})", "WARNING")
        return {}
    ctx.data.setdefault("optics", {})[name] = keys
    ctx.log(
        f"optics {name}: lens blur {keys['psf_sigma_px']:.3f} px, stray {100 * keys['stray_share']:.2f} % in "
        f"{keys['halo_sigma_px']:g} px"
    )
    return keys


def sphere_validation(ctx: StepContext, params: SphereParams) -> None:
    """Scan the three-sphere scene, georeference with the calibration, fit spheres of known diameter.

    A flange camera views the spheres from poses around them (the paper's validation: the views agree
    only if the calibration holds), reached by joint moves in turn clear of the cell. A camera fixed in
    the cell sees them from where it stands, in one capture: its RMSE holds the camera's noise and depth
    error, not an error of its camera_in_base (that moves every sphere alike); the sphere centres in
    sphere_validation.json (base frame) show that one against the spheres' known places. It is refused,
    naming the camera, when the spheres' centre is not in its view."""
    from cellctl.calibration import generate_calibration_poses, validate_spheres
    from cellctl.formats import read_pose_set, write_json
    from cellctl.geometry import apply_transform
    from cellctl.planning.collision import joint_moves_clear
    from cellctl.planning.views import PlannedView

    name = params.camera or next(iter(ctx.cameras))
    if name not in ctx.cameras:
        raise ConfigError(f"recipe names camera {name!r}, which the cell does not have ({', '.join(ctx.cameras)})")
    centre = (params.center_in_base or ctx.config.mesh.work_area_in_base).matrix
    fixed = _fixed(ctx, name)
    views: list[PlannedView] = []
    if fixed:
        if params.poses:
            raise ConfigError(
                f"sphere validation: camera {name} is fixed in the cell (eye_to_hand) and sees the spheres from "
                "where it stands; params.poses moves a flange camera (leave it out, or name one in params.camera)"
            )
        _spheres_in_view(ctx, name, centre[:3, 3])
    else:
        camera_in_tcp = _camera_in_tcp(ctx, name)
        if params.poses:
            pose_set = read_pose_set(ctx.config.resolve(params.poses))
        else:
            pose_set = generate_calibration_poses(
                centre,
                params.count,
                radius_m=params.distance_m,
                camera_in_tcp=camera_in_tcp,
                max_tilt_deg=25.0,
                reachable=joint_moves_clear(_collision_model(ctx), ctx.config.spray.clearance_m, ctx.robot.joints()),
            )
        views = [
            PlannedView(pose_name, tcp, tcp @ camera_in_tcp, None, float("nan"))
            for pose_name, tcp in zip(pose_set.names, pose_set.tcp_in_base, strict=True)
        ]
    clouds: list[NDArray[np.float64]] = []

    def georeference(view: PlannedView | None, capture: Capture, camera_in_base: NDArray[np.float64]) -> None:
        clouds.append(apply_transform(camera_in_base, _depth_points(capture)))

    count = visit(ctx, "spheres", views, [name], _frames(params), georeference)
    with ctx.timed("compute.sphere_fit"):
        points = np.concatenate(clouds)
        near = np.linalg.norm(points - centre[:3, 3], axis=1) < params.region_radius_m
        try:
            report = validate_spheres(points[near], [d / 2 for d in params.diameters_m])
        except ValueError as error:  # too few points near the centre, fewer sphere-like groups than spheres
            where = "from where it stands" if fixed else f"from {count} poses"
            raise MethodError(
                f"sphere validation ({name}, {where}): {error} within {params.region_radius_m:g} m of the centre"
            ) from None
    report = {"camera": name, "mount": "eye_to_hand" if fixed else "eye_in_hand", "captures": count, **report}
    write_json(ctx.session.path("sphere_validation.json"), report)
    rmse_mm = float(report.get("rmse_m", float("nan"))) * 1000
    ctx.session.set_results(sphere_rmse_mm=rmse_mm)
    where = "from where it stands (one view: a calibration error moves every sphere alike)" if fixed else "views"
    ctx.log(f"sphere validation ({name}): RMSE {rmse_mm:.2f} mm over {count} {where}")


def _spheres_in_view(ctx: StepContext, name: str, centre_in_base: NDArray[Any], margin_px: float = 20.0) -> None:
    """MethodError naming the fixed camera when the spheres' centre is not in its image (behind it, or
    outside the image less margin_px), as its session calibration and the device's intrinsics place it."""
    from cellctl.geometry import apply_transform, invert_transform

    camera = ctx.cameras[name].model
    local = apply_transform(invert_transform(_mount(ctx, name).camera_in_base(np.eye(4))), centre_in_base[None])[0]
    x, y, z = np.asarray(centre_in_base, float)
    if local[2] <= 0.05:
        why = f"behind it ({local[2]:.2f} m along its optical axis)"
    else:
        u = camera.fx * local[0] / local[2] + camera.cx
        v = camera.fy * local[1] / local[2] + camera.cy
        inside = margin_px <= u <= camera.width - 1 - margin_px and margin_px <= v <= camera.height - 1 - margin_px
        if inside:
            return
        why = f"outside its image (pixel {u:.0f}, {v:.0f} of {camera.width} x {camera.height})"
    raise MethodError(
        f"sphere validation: camera {name} is fixed in the cell (eye_to_hand) and cannot see the spheres from where "
        f"it stands: their centre ({x:.2f}, {y:.2f}, {z:.2f}) m is {why}; place them in its view "
        "(params.center_in_base) or validate a flange camera (params.camera)"
    )


def _depth_points(capture: Capture, stride: int = 2) -> NDArray[np.float64]:
    """Camera-frame points of every valid pixel (every stride-th), undistorted."""
    from cellctl.perception.common import back_project

    camera = capture.camera
    v, u = np.mgrid[0 : camera.height : stride, 0 : camera.width : stride]
    z = capture.depth_m[::stride, ::stride]
    valid = np.isfinite(z) & (z > 0)
    pixels = np.column_stack([u[valid], v[valid]]).astype(np.float64)
    return back_project(pixels, z[valid], camera)
