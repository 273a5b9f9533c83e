"""Where a demo's fused grid-point error comes from: extraction, the hand-eye mount, the arm, fusion.

A diagnosis of a `cellctl demo` output (its scan-and-plan session), offline: each capture of the
step is extracted once (cached), then georeferenced and fused (the session's own config, as
cellctl reconstruct does) with each camera pose a combination of

- the flange: as the controller reported it (pose.json, what the method has), or where the arm twin
  physically put it (the twin's KinematicError of the session's sim.seed at the capture's joints:
  pose.json's joints_deg where the session recorded them, else the inverse-kinematics branch that
  fits the truth best; the twin's 0.03 mm per-stop noise is not known here and stays in);
- the mount: the session's hand-eye calibration (or --calibration's), or the camera twin's true mount;
- the points: as extracted, or the true crossings seen from the true camera pose (a perfect
  extractor that finds what the extractor found),

and scored as the demo scores (cellctl.cell.demo.compare_with_truth), split along the mesh's normal
(+ towards the cameras) and across it, with the fused error's mean in the base frame; in the world
frame (the twin's) and in the controller's (the world less the arm's base-frame part, the true mount
with its flange-frame part: KinematicError.frame_parts, what no data of the cell can see). The per-view
tables give each view's extraction error in its camera frame (against the truth seen from the true
pose) and its pose error at the mesh (the method's pose against the true one, at the view's points).
Truth only scores here: nothing of it goes back into the cell.

    .venv/bin/python -m bench.decompose_demo_error DEMO_OUT [--step refined] [--cache FILE] [--views]
        [--calibration CAM.json] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from cellctl.kinematics import KinematicError

Array = NDArray[np.float64]


def capture_folders(session: Path, step: str) -> list[Path]:
    folder = session / "captures" / step
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))


def extracted(session: Path, step: str, config: Any, cache: Path | None) -> dict[str, tuple[Array, Array | None]]:
    """Camera-frame grid points (and sigmas) of every capture of the step, by folder name (cached)."""
    from cellctl.formats import read_capture
    from cellctl.reconstruction.session import _points_and_sigma, capture_grid

    if cache is not None and cache.is_file():
        data = np.load(cache)
        names = [str(n) for n in data["names"]]
        sigmas = set(data.files)
        return {n: (data[f"p_{n}"], data[f"s_{n}"] if f"s_{n}" in sigmas else None) for n in names}
    bar = config.mesh.bar_diameter_m
    found: dict[str, tuple[Array, Array | None]] = {}
    for path in capture_folders(session, step):
        points, sigma = _points_and_sigma(capture_grid(read_capture(path), config.mesh.pitch_m, bar_diameter_m=bar))
        found[path.name] = (points, sigma)
    if cache is not None:
        arrays: dict[str, Any] = {"names": np.array(list(found))}
        for name, (points, sigma) in found.items():
            arrays[f"p_{name}"] = points
            if sigma is not None:
                arrays[f"s_{name}"] = sigma
        np.savez(cache, **arrays)
    return found


def reported_flanges(session: Path, step: str) -> dict[str, Array]:
    from cellctl.formats import read_capture_pose

    return {p.name: read_capture_pose(p / "pose.json").tcp_in_base for p in capture_folders(session, step)}


def recorded_joints(session: Path, step: str) -> dict[str, Array] | None:
    """The joints the controller reported at each capture (pose.json joints_deg), if every capture has them."""
    from cellctl.formats import read_capture_pose

    poses = {p.name: read_capture_pose(p / "pose.json").joints_rad for p in capture_folders(session, step)}
    if any(q is None for q in poses.values()):
        return None
    return {name: np.asarray(q, float) for name, q in poses.items() if q is not None}


def robot_joints(
    reported: dict[str, Array],
    found: dict[str, tuple[Array, Array | None]],
    error: KinematicError,
    true_mount: Array,
    crossings: Array,
    pitch_m: float,
) -> dict[str, Array]:
    """The joints the robot had at each capture. The controller's pose does not say which inverse
    kinematics branch it was in (the scan moves to planned joints, the calibrate step by
    ik_nearest from where the robot stood), and the arm's error differs between branches (a wrist
    flip moves the camera 0.3-0.7 mm): among the branches, the one whose true camera pose puts the
    extracted points nearest the true crossings (a diagnosis: truth picks, it never feeds the cell)."""
    from cellctl import kinematics
    from cellctl.geometry import apply_transform

    joints = {}
    for name, pose in reported.items():
        points = found[name][0]
        best: tuple[float, Array] | None = None
        for q in kinematics.ik(pose):
            placed = apply_transform(error.true_flange(q) @ true_mount, points)
            distance = cKDTree(crossings).query(placed)[0]
            near = distance[distance < pitch_m / 4]
            cost = float(np.mean(near**2)) if len(near) else np.inf
            if best is None or cost < best[0]:
                best = (cost, np.asarray(q, float))
        if best is None:
            raise SystemExit(f"capture {name}: its reported flange pose has no inverse kinematics")
        joints[name] = best[1]
    return joints


def true_flanges(joints: dict[str, Array], error: KinematicError) -> dict[str, Array]:
    """Where the arm's flange physically was: error.true_flange at each capture's joints."""
    return {name: np.asarray(error.true_flange(q), float) for name, q in joints.items()}


def matched(points: Array, crossings: Array, pitch_m: float) -> tuple[NDArray[np.bool_], NDArray[np.intp]]:
    """For each point: is a crossing within a quarter pitch, and which."""
    distance, nearest = cKDTree(crossings).query(points)
    return distance < pitch_m / 4, nearest


def fuse(views: list[Array], origins: Array, sigmas: list[Array | None], config: Any) -> Array:
    from cellctl.reconstruction.fusion import fuse_detections

    fused = fuse_detections(
        views,
        config.scan.fusion_radius_m,
        config.mesh.pitch_m,
        config.scan.min_neighbours,
        view_origins_m=origins,
        sigmas_m=sigmas,
    )
    return np.asarray(fused.points_m, float).reshape(-1, 3)


def score(points: Array, crossings: Array, normals: Array, pitch_m: float) -> dict[str, Any]:
    """The demo's figures, the error's RMS along / across the normal and its mean vector (base, mm)."""
    from cellctl.cell.demo import compare_with_truth

    figures: dict[str, Any] = compare_with_truth(points, crossings, pitch_m)
    distance, nearest = cKDTree(points).query(crossings)
    keep = distance < pitch_m / 4
    error = points[nearest[keep]] - crossings[keep]
    along = np.sum(error * normals[keep], axis=1)
    across = error - along[:, None] * normals[keep]
    figures["normal_mean_mm"] = float(along.mean() * 1000)
    figures["normal_sd_mm"] = float(along.std() * 1000)
    figures["tangential_rms_mm"] = float(np.sqrt(np.mean(np.sum(across**2, axis=1))) * 1000)
    figures["mean_mm"] = (error.mean(axis=0) * 1000).tolist()
    figures["rmse_less_mean_mm"] = float(np.sqrt(np.mean(np.sum((error - error.mean(axis=0)) ** 2, axis=1))) * 1000)
    return figures


def mesh_normals(crossings: Array, pitch_m: float, camera_side: Array) -> Array:
    from cellctl.perception.robust import local_normals

    normals = np.asarray(local_normals(crossings, 1.6 * pitch_m), float)
    normals *= np.sign(np.sum((camera_side - crossings) * normals, axis=1))[:, None]
    return normals


def decompose(
    found: dict[str, tuple[Array, Array | None]],
    reported: dict[str, Array],
    physical: dict[str, Array],
    mounts: dict[str, Array],
    crossings: Array,
    config: Any,
    label: str,
) -> dict[str, Any]:
    """The fused error of every combination (points x flange x mount) and the per-view errors, in one frame
    (physical, mounts["true"] and crossings given in it)."""
    from cellctl.geometry import apply_transform, invert_transform

    pitch = config.mesh.pitch_m
    names = sorted(found)
    true_pose = {n: physical[n] @ mounts["true"] for n in names}
    perfect: dict[str, Array] = {}  # each extracted point replaced by its crossing seen from the true pose
    for n in names:
        points = found[n][0]
        ideal = points.copy()
        if len(points):
            hit, nearest = matched(apply_transform(true_pose[n], points), crossings, pitch)
            ideal[hit] = apply_transform(invert_transform(true_pose[n]), crossings[nearest[hit]])
        perfect[n] = ideal
    camera_side = np.mean([reported[n][:3, 3] for n in names], axis=0)
    normals = mesh_normals(crossings, pitch, camera_side)
    flanges = {"reported": reported, "true": physical}
    points_by: dict[str, Callable[[str], Array]] = {"extracted": lambda n: found[n][0], "perfect": lambda n: perfect[n]}
    results: dict[str, Any] = {}
    print(f"-- {label}", flush=True)
    for points_name, points_of in points_by.items():
        for flange_name, flange in flanges.items():
            for mount_name, mount in mounts.items():
                poses = {n: flange[n] @ mount for n in names}
                views = [apply_transform(poses[n], points_of(n)) for n in names]
                origins = np.array([poses[n][:3, 3] for n in names])
                f = score(fuse(views, origins, [found[n][1] for n in names], config), crossings, normals, pitch)
                key = f"{points_name} points, {flange_name} flange, {mount_name} mount"
                results[key] = f
                print(
                    f"{key:<50} {f['found']} found, {f['false_points']} false, RMSE {f['rmse_mm']:.3f} mm "
                    f"(max {f['max_error_mm']:.2f}); normal mean {f['normal_mean_mm']:+.3f} sd "
                    f"{f['normal_sd_mm']:.3f}, tangential {f['tangential_rms_mm']:.3f}; mean (base) "
                    f"{' '.join(f'{v:+.3f}' for v in f['mean_mm'])}, RMSE less it {f['rmse_less_mean_mm']:.3f}",
                    flush=True,
                )
    rows = []
    for n in names:
        points = found[n][0]
        hit, nearest = matched(apply_transform(true_pose[n], points), crossings, pitch)
        where = points[hit]

        def at_mesh(pose: Array, reference: Array, where: Array = where) -> Array:
            return apply_transform(pose, where) - apply_transform(reference, where)

        pose_error = at_mesh(reported[n] @ mounts["calibrated"], true_pose[n])
        rows.append(
            {
                "view": n,
                "points": int(hit.sum()),
                "extraction_mean_camera_mm": ((points - perfect[n])[hit].mean(axis=0) * 1000).tolist(),
                "pose_error_mean_base_mm": (pose_error.mean(axis=0) * 1000).tolist(),
                "pose_error_normal_mm": float(np.mean(np.sum(pose_error * normals[nearest[hit]], axis=1)) * 1000),
                "mount_part_base_mm": (
                    at_mesh(reported[n] @ mounts["calibrated"], reported[n] @ mounts["true"]).mean(axis=0) * 1000
                ).tolist(),
                "arm_part_base_mm": (at_mesh(reported[n] @ mounts["true"], true_pose[n]).mean(axis=0) * 1000).tolist(),
            }
        )
    results["views"] = rows
    for label_, key in (
        ("extraction error per view (camera x y z)", "extraction_mean_camera_mm"),
        ("pose error per view at the mesh (base)", "pose_error_mean_base_mm"),
        ("  of it the mount (base)", "mount_part_base_mm"),
        ("  of it the arm (base)", "arm_part_base_mm"),
    ):
        values = np.array([r[key] for r in rows])
        results[key] = {"mean": values.mean(axis=0).tolist(), "sd": values.std(axis=0).tolist()}
        print(
            f"{label_:<42} mean {' '.join(f'{v:+.3f}' for v in values.mean(axis=0))} mm, sd over views "
            f"{' '.join(f'{v:.3f}' for v in values.std(axis=0))}"
        )
    return results


def resolved(demo_out: Path, camera: str) -> dict[str, tuple[Array, Any]]:
    """The demo's calibration dataset solved again as the calibrate step does (robot model), with the
    joints its poses.json recorded and with the branch nearest READY instead: {label: (mount, estimated
    KinematicError)}."""
    import dataclasses

    from cellctl.calibration import calibrate
    from cellctl.formats import read_calibration_dataset

    sessions = sorted(demo_out.glob("sessions/*-calibrate"))
    if not sessions:
        raise SystemExit(f"{demo_out}: no calibrate session to solve again")
    dataset = read_calibration_dataset(sessions[-1] / "calibration_datasets" / camera)
    if any(view.joints_rad is None for view in dataset.views):
        raise SystemExit(f"{dataset.folder / 'poses.json'}: no joints_deg (a demo before 40c9cb2)")
    guessed = dataclasses.replace(dataset, views=tuple(dataclasses.replace(v, joints_rad=None) for v in dataset.views))
    out = {}
    for label, data in (("re-solved, joints nearest READY", guessed), ("re-solved, recorded joints", dataset)):
        result = calibrate(data, "tsai", robot_model=True)
        out[label] = (np.asarray(result.camera_transform, float), result.kinematic_error)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo_out", type=Path)
    parser.add_argument("--step", default="refined")
    parser.add_argument("--cache", type=Path, help="an .npz for the extracted points (made if missing)")
    parser.add_argument("--views", action="store_true", help="print the per-view table")
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--calibration", type=Path, help="another CAM.json (camera_in_tcp) in place of the session's")
    parser.add_argument(
        "--resolve",
        action="store_true",
        help="also solve the calibration dataset again (recorded joints / READY branch) and georeference with its "
        "kinematic estimate (what the method could do; controller frame)",
    )
    args = parser.parse_args()
    from cellctl.cell.replay import session_config
    from cellctl.cell.simcell import SimScene, true_camera_in_tcp
    from cellctl.geometry import apply_transform, invert_transform, transform_difference
    from cellctl.reconstruction.georeference import read_camera_mount
    from drivers.robot.sim_controller import arm_error

    sessions = sorted(args.demo_out.glob("sessions/*-scan-and-plan"))
    if not sessions or not (args.demo_out / "scene.yaml").is_file():
        raise SystemExit(f"{args.demo_out}: expected a demo output (sessions/*-scan-and-plan and scene.yaml)")
    session = sessions[-1]
    config = session_config(session)
    crossings = np.asarray(SimScene(str(args.demo_out / "scene.yaml")).truth()["grid_points_m"], float)
    camera = config.cameras[0]
    calibration = args.calibration or session / "calibration" / f"{camera.name}.json"
    calibrated = np.asarray(read_camera_mount(calibration).matrix, float)
    true_mount = np.asarray(true_camera_in_tcp(camera), float)
    found = extracted(session, args.step, config, args.cache)
    reported = reported_flanges(session, args.step)
    error = arm_error(config.sim.seed)
    base, flange, rest = error.frame_parts()
    recorded = recorded_joints(session, args.step)
    joints = recorded or robot_joints(reported, found, error, true_mount, crossings, config.mesh.pitch_m)
    print(
        f"{session.name}, step {args.step}: {len(found)} views; sim.seed {config.sim.seed}: the arm twin's lengths "
        f"a1 a2 c1 c2 c3 c4 {' '.join(f'{v * 1000:+.3f}' for v in error.lengths_m)} mm, joint offsets "
        f"{' '.join(f'{v * 1000:+.3f}' for v in error.offsets_rad)} mrad; the joints "
        + ("recorded in pose.json" if recorded else "of the branch that fits the truth best (pose.json has none)"),
        flush=True,
    )
    results: dict[str, Any] = {}
    for frame, mounts, physical, truth in (
        ("world", {"calibrated": calibrated, "true": true_mount}, true_flanges(joints, error), crossings),
        (
            "controller",
            {"calibrated": calibrated, "true": flange @ true_mount},
            true_flanges(joints, rest),
            apply_transform(invert_transform(base), crossings),
        ),
    ):
        t, r = transform_difference(calibrated, mounts["true"])
        label = f"{frame} frame: the calibrated mount {t * 1000:.3f} mm / {r * 1000:.3f} mrad off the true one" + (
            " (F @ true: the flange frame the controller's poses carry)" if frame == "controller" else ""
        )
        results[frame] = decompose(found, reported, physical, mounts, truth, config, label)
        if args.views:
            for row in results[frame]["views"]:
                print(
                    f"{row['view']} {row['points']:3d} pts  extraction (camera) "
                    f"{' '.join(f'{v:+.2f}' for v in row['extraction_mean_camera_mm'])}  pose (base) "
                    f"{' '.join(f'{v:+.2f}' for v in row['pose_error_mean_base_mm'])} "
                    f"(normal {row['pose_error_normal_mm']:+.2f})  mount "
                    f"{' '.join(f'{v:+.2f}' for v in row['mount_part_base_mm'])}  arm "
                    f"{' '.join(f'{v:+.2f}' for v in row['arm_part_base_mm'])}"
                )
    if args.resolve:
        if recorded is None:
            raise SystemExit("--resolve needs the joints recorded in pose.json (a demo after 40c9cb2)")
        from cellctl import kinematics

        truth = apply_transform(invert_transform(base), crossings)
        normals = mesh_normals(truth, config.mesh.pitch_m, np.mean([reported[n][:3, 3] for n in found], axis=0))
        names = sorted(found)
        print("-- controller frame, the calibration solved again")
        for label, (mount, estimate) in resolved(args.demo_out, camera.name).items():
            t, r = transform_difference(mount, flange @ true_mount)
            for corrected in (False, True):
                if corrected and estimate is None:
                    continue
                poses = {
                    n: (
                        reported[n] @ invert_transform(kinematics.fk(joints[n])) @ estimate.true_flange(joints[n])
                        if corrected
                        else reported[n]
                    )
                    @ mount
                    for n in names
                }
                views = [apply_transform(poses[n], found[n][0]) for n in names]
                origins = np.array([poses[n][:3, 3] for n in names])
                f = score(
                    fuse(views, origins, [found[n][1] for n in names], config), truth, normals, config.mesh.pitch_m
                )
                key = f"{label}{', flanges by its kinematic estimate' if corrected else ''}"
                results.setdefault("resolved", {})[key] = {
                    **f,
                    "mount_error_mm": t * 1000,
                    "mount_error_mrad": r * 1000,
                }
                print(
                    f"{key:<70} mount {t * 1000:.3f} mm / {r * 1000:.3f} mrad; RMSE {f['rmse_mm']:.3f} mm (max "
                    f"{f['max_error_mm']:.2f}); normal mean {f['normal_mean_mm']:+.3f}, tangential "
                    f"{f['tangential_rms_mm']:.3f}",
                    flush=True,
                )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
