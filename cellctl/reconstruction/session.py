"""Offline re-run of a recorded session: captures -> grid points -> base frame -> fusion -> surface.

A session folder holding only calibration/CAM.json and captures/STEP/NNN/ (capture folders with
pose.json naming their camera) is enough. Missing captures, poses or calibration are the user's
mistake (FormatError, one line); a view whose points disagree with the others is left out and
reported with its reason.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cellctl.errors import FormatError
from cellctl.formats import (
    Capture,
    metres_as_millimetres,
    read_capture,
    read_capture_pose,
    write_json,
    write_surface,
)
from cellctl.reconstruction.fusion import FusedGrid, fuse_detections
from cellctl.reconstruction.georeference import CameraMount, read_camera_mount

if TYPE_CHECKING:
    from cellctl.perception import GridPoints
from cellctl.reconstruction.material import material_volume_m3
from cellctl.reconstruction.surface import build_surface

log = logging.getLogger(__name__)

# an extractor gives a capture's camera-frame grid points: (N, 3), or GridPoints (its sigma_m then
# weighs the points in fusion)
Extractor = Callable[[Capture, "float | None"], "NDArray[np.float64] | GridPoints"]


def capture_grid(
    capture: Capture, pitch_m: float | None, bar_diameter_m: float | None = None, stray_share: float | None = None
) -> GridPoints:
    """The extractor: a capture's camera-frame grid points (GridPoints, with their sigmas) by
    cellctl.perception's robust method, with its intensity image and its camera.json optics
    (stray_share None: the capture's own). functools.partial(capture_grid, bar_diameter_m=D) is an
    Extractor for a known bar diameter."""
    from cellctl.perception import extract_grid_points

    return extract_grid_points(
        capture.depth_m, capture.camera, pitch_m, "robust", bar_diameter_m, capture.intensity, stray_share=stray_share
    )


def _points_and_sigma(found: Any) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """(N, 3) points and their (N, 3) sigmas (None where not given) of an extractor's result."""
    sigma = getattr(found, "sigma_m", None)
    points = np.asarray(getattr(found, "points_m", found), float).reshape(-1, 3)
    return points, None if sigma is None else np.asarray(sigma, float).reshape(-1, 3)


@dataclass
class ReconstructionResult:
    """What one step's reconstruction gives; grid points and surface in the robot base frame."""

    step: str
    grid_points_m: NDArray[np.float64]
    counts: NDArray[np.int64]
    area_m2: float
    volume_m3: float
    surface: Path | None
    grid_points_path: Path
    views: list[str]  # capture names ("STEP/NNN") in fusion order
    rejected: dict[str, str] = field(default_factory=dict)  # capture name -> reason
    fused: FusedGrid | None = None
    surface_method: str = "grid"
    timings_s: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)  # e.g. a camera whose views were all left out

    def to_json(self) -> dict[str, Any]:
        """The contract's keys (grid_points_m, area_m2, volume_m3, surface) plus what else was found."""
        fused = self.fused
        return {
            "grid_points_m": self.grid_points_m.tolist(),
            "area_m2": self.area_m2,
            "volume_m3": self.volume_m3,
            "surface": str(self.surface) if self.surface else None,
            "step": self.step,
            "surface_method": self.surface_method,
            "counts": self.counts.tolist(),
            "pitch_m": fused.pitch_m if fused and np.isfinite(fused.pitch_m) else None,
            "views_used": len(self.views) - len(self.rejected),
            "rejected": [{"capture": name, "reason": reason} for name, reason in self.rejected.items()],
            "unchecked": [self.views[i] for i in fused.unchecked_views] if fused else [],
            "missing_crossings": len(fused.missing_rc) if fused else 0,
            "bent_bar_crossings": len(fused.kinks) if fused else 0,
            "warnings": self.warnings,
            "timings_s": self.timings_s,
        }


def session_steps(session_dir: Path) -> list[str]:
    """The capture steps of a session (captures/STEP/), sorted by name."""
    captures = session_dir / "captures"
    if not captures.is_dir():
        raise FormatError(f"{captures}: missing captures folder (expected captures/STEP/NNN/ capture folders)")
    steps = sorted(p.name for p in captures.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not steps:
        raise FormatError(f"{captures}: no capture steps (expected captures/STEP/NNN/ capture folders)")
    return steps


def reconstruct_session(
    session_dir: str | Path,
    pitch_m: float | None = None,
    step: str | None = None,
    extract: Extractor | None = None,
    layer_thickness_m: float = 0.03,
    bar_diameter_m: float | None = None,
    radius_m: float = 0.005,
    min_neighbours: int = 2,
    surface_method: str = "grid",
    points_by_capture: dict[str, Any] | None = None,
) -> ReconstructionResult:
    """Reconstruct one step of a session (the last step by name when step is None).

    Writes grid_points_STEP.json ({"grid_points_m", "counts", "spread_m", "rows", "cols", ...}) and
    surface_STEP.ply into the session folder. The volume is for layer_thickness_m, less the rebar
    when bar_diameter_m is given. extract(capture, pitch_m) -> (N, 3) camera-frame grid points, by
    default the robust extractor of cellctl.perception; points_by_capture: grid points the caller
    already extracted, by capture folder name ("NNN"), whose depth images are then not decoded
    ((N, 3) or GridPoints). Points with sigmas (GridPoints.sigma_m) are weighed by them in fusion.
    """
    session = Path(session_dir)
    if not session.is_dir():
        raise FormatError(f"{session}: not a session folder (no such directory)")
    steps = session_steps(session)
    if step is None:
        step = steps[-1]
    elif step not in steps:
        raise FormatError(f"{session / 'captures'}: no step {step!r} (have {', '.join(steps)})")
    timings: dict[str, float] = {}
    started = time.perf_counter()
    extract = extract or partial(capture_grid, bar_diameter_m=bar_diameter_m)
    if pitch_m is not None:
        _check_pitch(session / "captures" / step, pitch_m, extract, set(points_by_capture or ()))
    names, views, origins, cameras, sigmas, no_depth = _load_views(session, step, pitch_m, extract, points_by_capture)
    timings["extract_s"] = time.perf_counter() - started

    started = time.perf_counter()
    fused = fuse_detections(views, radius_m, pitch_m, min_neighbours, view_origins_m=origins, sigmas_m=sigmas)
    timings["fuse_s"] = time.perf_counter() - started
    rejected = {names[i]: reason for i, reason in sorted(fused.rejected_views.items())}
    for i, view in enumerate(views):  # a view that gave nothing to fuse is left out too, and says why
        if len(view) == 0 and names[i] not in rejected:
            rejected[names[i]] = "no valid depth in its depth.png" if names[i] in no_depth else "no grid points found"
    rejected = dict(sorted(rejected.items()))
    for name, reason in rejected.items():
        log.warning("%s: left out: %s", name, reason)
    warnings = _camera_warnings(session, cameras, fused)
    for warning in warnings:
        log.warning("%s", warning)

    started = time.perf_counter()
    surface = None
    method = surface_method if fused.has_topology or surface_method != "grid" else "poisson"
    if len(fused) >= 3:
        try:
            surface = build_surface(fused, method)
        except ValueError as error:
            log.warning("step %s: no surface: %s", step, error)
    timings["surface_s"] = time.perf_counter() - started
    area = surface.area_m2 if surface is not None else 0.0
    volume = (
        material_volume_m3(surface, layer_thickness_m, bar_diameter_m, fused.pitch_m) if surface is not None else 0.0
    )

    points_path = session / f"grid_points_{step}.json"
    write_json(points_path, _grid_points_payload(step, fused, names, rejected))
    surface_path = session / f"surface_{step}.ply"
    if surface is not None:
        write_surface(surface_path, surface)
    else:
        surface_path.unlink(missing_ok=True)  # never leave an earlier run's surface beside these points
    return ReconstructionResult(
        step=step,
        grid_points_m=fused.points_m,
        counts=fused.counts,
        area_m2=area,
        volume_m3=volume,
        surface=surface_path if surface is not None else None,
        grid_points_path=points_path,
        views=names,
        rejected=rejected,
        fused=fused,
        surface_method=method,
        timings_s=timings,
        warnings=warnings,
    )


PITCH_TOLERANCE = 0.1  # the views' own pitch may differ from the design pitch by this share at most
PITCH_VIEWS = 3  # views whose own pitch is estimated (the median is compared)


def _check_pitch(folder: Path, pitch_m: float, extract: Extractor, known: set[str]) -> None:
    """The design pitch against the one the step's first views show (extracted with no pitch given: the
    extractor's estimate, the median of up to PITCH_VIEWS): a pitch 6x off gave a few stray points and a
    wrong area without a word. Views that estimate none (no mesh: an as-built scan) are not judged, nor
    the known ones (points_by_capture: their depth images are not decoded)."""
    estimates: list[float] = []
    seen: list[str] = []
    for path in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if len(estimates) == PITCH_VIEWS:
            break
        if path.name in known:
            continue
        try:
            found = extract(read_capture(path), None)
        except FormatError:
            continue  # _load_views names what is wrong with it
        own = getattr(found, "pitch_m", None)
        if own is not None and getattr(found, "pitch_estimated", False) and np.isfinite(own):
            estimates.append(float(own))
            seen.append(path.name)
    if not estimates:
        return
    own_pitch = float(np.median(estimates))
    if abs(own_pitch / pitch_m - 1.0) > PITCH_TOLERANCE:
        raise FormatError(
            f"{folder}: the mesh pitch given, {pitch_m:g} m (--pitch or the config's mesh.pitch_m), is not the "
            f"pitch the views show: {own_pitch:.4g} m between crossings (views {', '.join(seen)}; more than "
            f"{PITCH_TOLERANCE:.0%} apart)"
        )


def _load_views(
    session: Path, step: str, pitch_m: float | None, extract: Extractor, known: dict[str, Any] | None = None
) -> tuple[list[str], list[NDArray[Any]], NDArray[Any], list[str], list[NDArray[Any] | None], set[str]]:
    """Every capture of a step as base-frame grid points, with its name, camera centre, camera and the
    points' sigmas (None where the extractor gives none; their size does not depend on the frame), and
    the names of the captures read whose depth image holds no valid depth at all.

    known: camera-frame grid points already extracted, by capture folder name; those captures'
    depth images are not read again (only their pose.json).
    """
    folder = session / "captures" / step
    captures = sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not captures:
        raise FormatError(f"{folder}: no capture folders in this step")
    calibrations: dict[str, CameraMount] = {}
    names, views, origins, cameras = [], [], [], []
    sigmas: list[NDArray[Any] | None] = []
    tcps: list[NDArray[Any]] = []
    no_depth: set[str] = set()
    for path in captures:
        if not (path / "pose.json").is_file():
            raise FormatError(f"{path / 'pose.json'}: missing pose (every capture of a session needs its TCP pose)")
        if known is not None and path.name in known:
            capture = None
            points_camera, sigma = _points_and_sigma(known[path.name])
            pose = read_capture_pose(path / "pose.json")
        else:
            capture, points_camera, sigma = read_capture(path), None, None
            assert capture.pose is not None  # its pose.json is there (checked above)
            pose = capture.pose
        camera_name = pose.camera
        if camera_name not in calibrations:
            calibration = session / "calibration" / f"{camera_name}.json"
            if not calibration.is_file():
                raise FormatError(
                    f"{calibration}: missing calibration for camera {camera_name!r} named in {path / 'pose.json'}"
                )
            calibrations[camera_name] = read_camera_mount(calibration)  # camera_in_tcp, or camera_in_base
        mount = calibrations[camera_name]
        if points_camera is None:
            assert capture is not None  # the captures not known were read
            points_camera, sigma = _points_and_sigma(extract(capture, pitch_m))
            if not np.isfinite(capture.depth_m).any():
                no_depth.add(f"{step}/{path.name}")
        names.append(f"{step}/{path.name}")
        views.append(mount.georeference(points_camera, pose.tcp_in_base))
        origins.append(mount.camera_in_base(pose.tcp_in_base)[:3, 3])
        cameras.append(camera_name)
        sigmas.append(sigma)
        log.debug("%s: %d grid points", names[-1], len(points_camera))
        tcps.append(pose.tcp_in_base)
    farthest = metres_as_millimetres(tcps)
    if farthest is not None:
        raise FormatError(
            f"{captures[-1] / 'pose.json'}: every tcp pos_mm of step {step} is within {farthest * 1000:.1f} mm of the "
            "robot's base origin, where no flange can be: pos_mm must be millimetres (it looks like metres)"
        )
    return names, views, np.asarray(origins).reshape(-1, 3), cameras, sigmas, no_depth


def _camera_warnings(session: Path, cameras: list[str], fused: FusedGrid) -> list[str]:
    """A camera most of whose checked views were left out points at its calibration, not the poses."""
    warnings = []
    for name in sorted(set(cameras)):
        own = [i for i, camera in enumerate(cameras) if camera == name and i not in fused.unchecked_views]
        bad = [i for i in own if i in fused.rejected_views]
        if len(bad) >= 2 and len(bad) >= 0.8 * len(own):
            warnings.append(
                f"{len(bad)} of the {len(own)} checked views of camera {name} were left out: "
                f"check its hand-eye calibration {session / 'calibration' / (name + '.json')}"
            )
    return warnings


def _grid_points_payload(step: str, fused: FusedGrid, names: list[str], rejected: dict[str, str]) -> dict[str, Any]:
    payload = {
        "step": step,
        "frame": "base",
        "pitch_m": fused.pitch_m if np.isfinite(fused.pitch_m) else None,
        "grid_points_m": fused.points_m,
        "counts": fused.counts,
        "spread_m": fused.spread_m,
        "views": [[names[i] for i in ids] for ids in fused.view_ids],
        "rejected": [{"capture": name, "reason": reason} for name, reason in rejected.items()],
    }
    if fused.has_topology:
        payload.update(
            rows=fused.rows, cols=fused.cols, missing_rc=fused.missing_rc, kinks=[list(k) for k in fused.kinks]
        )
    return payload
