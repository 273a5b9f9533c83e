"""The paper's Fig. 9/10 experiment in the simulator: grid point accuracy against distance and angle.

A planar mesh of 4 mm bars (13 x 12 = 156 crossings at 50 mm, as in the paper's Sect. 5), a white
wall 2 m behind it, the camera 0.4 to 1.4 m away and turned 0 to 50 degrees about the mesh's
vertical axis; 10 frames averaged per view. For both methods and every view: sigma_X, sigma_Y,
sigma_Z (empirical standard deviations of the differences to truth, camera frame, like Fig. 10),
the bias and the RMS error (bias included), the grid points found out of those visible, and the
false points (matching no crossing). Since each method's sigma is over the crossings IT found (the
paper's method finds only the easy ones at steep views), the errors are also given on the common
subset: the crossings both "robust" and "paper" found in the same frame. A verdict checks the issue's
targets for "robust" per view and whether it beats the paper's method on every view (more found,
fewer false, common-subset RMS per axis no higher). "robust" removes the lens's stray light (its share,
as a calibration of the camera would give it); "robust, stray light not corrected" is the same
method without that calibration.

    .venv/bin/python -m bench.accuracy_extract [--quick] [--seeds N] [--out docs]

--seeds N renders every view with N noise seeds: counts are then means per seed, sigma, bias and
RMS are over the errors of all seeds pooled. Writes docs/extract_accuracy.md (verdict and table) and
docs/extract_accuracy.png (plot like Fig. 10).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DISTANCES_M = (0.4, 0.6, 0.8, 1.0, 1.2, 1.4)
ANGLES_DEG = (0, 10, 20, 30, 40, 50)
QUICK_DISTANCES_M = (0.4, 0.7, 1.0, 1.4)
QUICK_ANGLES_DEG = (0, 25, 50)
PITCH_M = 0.05
BAR_M = 0.004
FRAMES = 10
METHODS = ("paper", "robust")
UNCORRECTED = "robust, stray light not corrected"  # the robust method without the lens's stray-light share
REFERENCE = "paper"  # the baseline every other method's common subset is taken with
# the targets for robust
NEAR_M = 1.0  # "up to 1 m"
FAR_M = 1.4  # "at 1.4 m"
ERROR_TARGET_MM = 2.0  # per axis, up to NEAR_M
FOUND_FAR_TARGET = 0.9  # share of the visible crossings found at FAR_M
FALSE_TARGET = 0.01  # share of the extracted points that match no crossing
SEED_STRIDE = 10_000  # noise seed k of a view is seed + 100 i + j + SEED_STRIDE k (k = 0 is the one-seed run)


def simulated_stray_share() -> float:
    """The simulated lens's stray light share (tof.ToFPhysics), which a calibration of the camera gives."""
    from drivers.sim.tof import ToFPhysics

    return ToFPhysics().stray_fraction


@dataclass
class View:
    """One rendered view and its truth: all crossings in the camera frame and which are visible."""

    distance_m: float
    angle_deg: float
    depth_m: np.ndarray
    intensity: np.ndarray
    crossings_m: np.ndarray
    visible: np.ndarray


def paper_scene(background_m: float = 2.0) -> Any:
    from drivers.sim.scenes import scene_by_name

    size = (12 * PITCH_M, 11 * PITCH_M)  # 13 x 12 crossings
    return scene_by_name("mesh_planar", pitch_m=PITCH_M, bar_diameter_m=BAR_M, size_m=size, background_m=background_m)


def render_view(scene: Any, camera: Any, distance_m: float, angle_deg: float, seed: int, frames: int = FRAMES) -> View:
    """Render one view; truth: every crossing of the mesh (camera frame) and the visible ones."""
    from cellctl.geometry import apply_transform, invert_transform
    from drivers.sim.render import render_frame

    pose = scene.camera_pose(distance_m, angle_deg)
    frame = render_frame(scene, camera, pose, frames=frames, rng=np.random.default_rng(seed))
    mesh = scene.mesh
    crossings = apply_transform(invert_transform(pose), mesh.grid_points_world())
    seen = {tuple(index) for index in np.asarray(frame.truth["grid_indices"]).tolist()}
    visible = np.array([tuple(index) in seen for index in mesh.grid_indices().tolist()], bool)
    visible &= clear_of_border(crossings, camera, mesh.bar_diameter_m)
    return View(distance_m, angle_deg, frame.depth_m, frame.intensity, crossings, visible)


def clear_of_border(crossings_m: np.ndarray, camera: Any, bar_m: float) -> np.ndarray:
    """Crossings whose bars stay in the image for at least one apparent bar width from the crossing.

    The renderer counts a crossing visible if its centre projects into the image; one within a bar
    width of the border has a bar cut lengthwise by the border (its centre line cannot be measured)
    or leaving the image at once, so no method can locate it: the benchmark does not count it."""
    z = np.maximum(crossings_m[:, 2], 1e-6)
    u = camera.fx * crossings_m[:, 0] / z + camera.cx
    v = camera.fy * crossings_m[:, 1] / z + camera.cy
    margin = 0.5 * (camera.fx + camera.fy) * bar_m / z - 0.5  # pixel centres run from 0 to size - 1
    inside_u = (u >= margin) & (u <= camera.width - 1 - margin)
    return np.asarray(inside_u & (v >= margin) & (v <= camera.height - 1 - margin))


def default_stray_share(camera: Any, method: str) -> float:
    """The stray light share a method is given: robust the camera's calibrated one (CameraModel.stray_share)
    or, while the camera carries none, the simulated lens's (what a calibration would give); others none."""
    if method != "robust":
        return 0.0
    calibrated = getattr(camera, "stray_share", None)
    return float(calibrated) if calibrated is not None else simulated_stray_share()


def evaluate(
    view: View, camera: Any, method: str, bar_known: bool = True, stray_share: float | None = None
) -> dict[str, Any]:
    """One method on one view (one row). stray_share None: default_stray_share; "robust, stray light
    not corrected" (like "paper") gets 0. The row keeps its Score ("score") for the common subset."""
    from cellctl.perception import extract_grid_points
    from cellctl.perception.scoring import score

    if stray_share is None:
        stray_share = default_stray_share(camera, method)
    started = time.perf_counter()
    grid = extract_grid_points(
        view.depth_m,
        camera,
        PITCH_M,
        "paper" if method == "paper" else "robust",
        BAR_M if bar_known else None,
        view.intensity,
        stray_share=stray_share,
    )
    elapsed = time.perf_counter() - started
    result = score(grid.points_m, view.crossings_m, view.visible)
    detected = detected_in_image(grid.pixels, view, camera)
    return score_row(view.distance_m, view.angle_deg, method, result, detected, 1000 * elapsed, stray_share)


def score_row(
    distance_m: float,
    angle_deg: float,
    method: str,
    result: Any,
    detected: int,
    ms: float = float("nan"),
    stray_share: float = 0.0,
) -> dict[str, Any]:
    """The row of one method on one view (one seed) from its Score; detected: see detected_in_image."""
    return {
        "detected": detected,
        "distance_m": distance_m,
        "angle_deg": angle_deg,
        "method": method,
        "stray_share": float(stray_share),
        "sigma_mm": result.sigma_mm,
        "bias_mm": result.bias_mm,
        "rms_mm": result.rms_mm,
        "found": result.found,
        "visible": result.visible,
        "false": result.false,
        "extracted": result.extracted,
        "ms": ms,
        "score": result,
    }


def reference_of(method: str) -> str:
    """The method a method's common subset is taken with: the paper's for every other, robust for the paper's."""
    return "robust" if method == REFERENCE else REFERENCE


def add_common(view_rows: list[dict[str, Any]]) -> None:
    """Rows of one view (one noise seed, one per method): each gets "common_errors_m", its errors on
    the crossings it and reference_of(its method) both matched, in the same order for both, and
    "common_n", "common_sigma_mm", "common_rms_mm"."""
    from cellctl.perception.scoring import common_crossings, rms_mm, sigma_mm

    by_method = {row["method"]: row for row in view_rows}
    for row in view_rows:
        other = by_method.get(reference_of(row["method"]))
        crossings = common_crossings(row["score"], other["score"]) if other is not None else np.zeros(0, int)
        row["common_errors_m"] = row["score"].errors_at(crossings)
        row["common_n"] = len(crossings)
        row["common_sigma_mm"] = sigma_mm(row["common_errors_m"])
        row["common_rms_mm"] = rms_mm(row["common_errors_m"])


COUNTS = ("found", "visible", "false", "extracted", "detected", "common_n", "ms")


def pool(seed_rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One method on one view over several noise seeds: counts (and ms) the mean per seed; sigma, bias
    and RMS (all and common subset) over the errors of all seeds pooled. One seed: its row unchanged."""
    from cellctl.perception.scoring import bias_mm, rms_mm, sigma_mm

    first = seed_rows[0]
    keys = ("distance_m", "angle_deg", "method", "stray_share")
    if any(tuple(row[k] for k in keys) != tuple(first[k] for k in keys) for row in seed_rows):
        raise ValueError("pool: rows of different views or methods")
    errors = np.concatenate([row["score"].errors_m for row in seed_rows]).reshape(-1, 3)
    common = np.concatenate([row["common_errors_m"] for row in seed_rows]).reshape(-1, 3)
    out = {k: first[k] for k in keys}
    out.update({k: float(np.mean([row[k] for row in seed_rows])) for k in COUNTS})
    if len(seed_rows) == 1:
        out.update({k: first[k] for k in COUNTS})  # exact integers for one seed
    out.update(
        seeds=len(seed_rows),
        errors_m=errors,
        common_errors_m=common,
        sigma_mm=sigma_mm(errors),
        bias_mm=bias_mm(errors),
        rms_mm=rms_mm(errors),
        common_sigma_mm=sigma_mm(common),
        common_rms_mm=rms_mm(common),
    )
    return out


def detected_in_image(pixels: np.ndarray, view: View, camera: Any) -> int:
    """Visible crossings with an extracted point within a quarter of the local grid spacing in the
    image, whatever its depth: detection apart from range accuracy."""
    from scipy.spatial import cKDTree

    if len(pixels) == 0:
        return 0
    rays = view.crossings_m / view.crossings_m[:, 2:]
    truth_px = np.column_stack([camera.fx * rays[:, 0] + camera.cx, camera.fy * rays[:, 1] + camera.cy])
    spacing = cKDTree(truth_px).query(truth_px, k=2)[0][:, 1]
    distance = cKDTree(pixels).query(truth_px)[0]
    return int(np.sum(view.visible & (distance <= 0.25 * spacing)))


def run(
    distances: tuple[float, ...] = DISTANCES_M,
    angles: tuple[float, ...] = ANGLES_DEG,
    seed: int = 0,
    log: Any = print,
    seeds: int = 1,
) -> list[dict[str, Any]]:
    """Every view with every method (paper, robust, robust without stray light correction), each view
    rendered with `seeds` noise seeds; one pooled row per view and method (see pool)."""
    from drivers.sim.optics import helios_camera_model

    if seeds < 1:
        raise ValueError(f"seeds must be at least 1, got {seeds}")
    camera = helios_camera_model()
    scene = paper_scene()
    rows = []
    for i, distance in enumerate(distances):
        for j, angle in enumerate(angles):
            per_seed = []
            for k in range(seeds):
                view = render_view(scene, camera, distance, angle, seed + 100 * i + j + SEED_STRIDE * k)
                view_rows = [evaluate(view, camera, method) for method in (*METHODS, UNCORRECTED)]
                add_common(view_rows)
                per_seed.append(view_rows)
            for m, method in enumerate((*METHODS, UNCORRECTED)):
                rows.append(pool([view_rows[m] for view_rows in per_seed]))
                row = rows[-1]
                log(
                    f"   {distance:.1f} m {angle:4.0f} deg {method:6s} found {_count(row['found'])}/"
                    f"{_count(row['visible'])} false {_count(row['false'])}  sigma XYZ {_fmt(row['sigma_mm'])} mm  "
                    f"RMS {_fmt(row['rms_mm'])} mm  common {_count(row['common_n'])}: RMS "
                    f"{_fmt(row['common_rms_mm'])} mm"
                )
    return rows


def _fmt(values: Any) -> str:
    return " ".join(f"{v:5.1f}" if np.isfinite(v) else "  -  " for v in values)


def _count(value: float) -> str:
    """A count: an integer as such, a mean over seeds with one decimal."""
    return f"{value:.0f}" if float(value).is_integer() else f"{value:.1f}"


def _xyz(values: Any) -> str:
    return " / ".join(f"{v:.1f}" if np.isfinite(v) else "-" for v in values)


def view_name(row: dict[str, Any]) -> str:
    return f"{row['distance_m']:.1f} m {row['angle_deg']:.0f} deg"


def table(rows: list[dict[str, Any]]) -> str:
    """One line per view and method: counts, sigma, bias and RMS per axis, and sigma and RMS on the common subset."""
    lines = [
        "| distance m | angle deg | method | found / visible | detected in image | false "
        "| sigma X / Y / Z mm | bias X / Y / Z mm | RMS X / Y / Z mm | common | common sigma X / Y / Z mm "
        "| common RMS X / Y / Z mm |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row['distance_m']:.1f} | {row['angle_deg']:.0f} | {row['method']} "
            f"| {_count(row['found'])} / {_count(row['visible'])} | {_count(row['detected'])} | {_count(row['false'])} "
            f"| {_xyz(row['sigma_mm'])} | {_xyz(row['bias_mm'])} | {_xyz(row['rms_mm'])} | {_count(row['common_n'])} "
            f"| {_xyz(row['common_sigma_mm'])} | {_xyz(row['common_rms_mm'])} |"
        )
    return "\n".join(lines)


def near_and_far(rows: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The rows of views up to NEAR_M, and of views at FAR_M."""
    near = [r for r in rows if r["distance_m"] <= NEAR_M + 1e-9]
    far = [r for r in rows if abs(r["distance_m"] - FAR_M) <= 1e-9]
    return near, far


def pooled(rows: list[dict[str, Any]], part: str, whole: str) -> float:
    """A share pooled over rows: the sum of one count over the sum of another (e.g. found / visible)."""
    return float(sum(r[part] for r in rows) / max(sum(r[whole] for r in rows), 1))


def summary(rows: list[dict[str, Any]]) -> str:
    """The issue's targets, checked per method."""
    out = []
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        near, far = near_and_far(mine)
        worst_sigma = np.nanmax([np.nanmax(r["sigma_mm"]) for r in near]) if near else float("nan")
        found_near, found_far = pooled(near, "found", "visible"), pooled(far, "found", "visible")
        detected_far = pooled(far, "detected", "visible")
        false, false_near = pooled(mine, "false", "extracted"), pooled(near, "false", "extracted")
        median_sigma = _fmt(np.nanmedian([r["sigma_mm"] for r in near], axis=0)).strip()
        out.append(
            f"{method}: up to {NEAR_M:g} m worst sigma {worst_sigma:.1f} mm (median X/Y/Z {median_sigma}), "
            f"found {100 * found_near:.1f} %; at {FAR_M:g} m found {100 * found_far:.1f} % "
            f"(detected in the image {100 * detected_far:.1f} %); false {100 * false:.2f} % "
            f"({100 * false_near:.2f} % up to {NEAR_M:g} m)"
        )
    return "\n".join(out)


@dataclass
class Check:
    """One target or comparison: met when no view fails it; failing names the views with their figures."""

    name: str
    met: bool
    failing: list[str]
    detail: str = ""


def _worst_axis(values_mm: Any) -> str:
    axis = int(np.nanargmax(values_mm)) if np.any(np.isfinite(values_mm)) else 0
    return f"{'XYZ'[axis]} {values_mm[axis]:.2f} mm" if np.isfinite(values_mm[axis]) else "no figure"


def target_checks(rows: list[dict[str, Any]], method: str = "robust") -> list[Check]:
    """The issue's targets for `method`, each checked on every view it concerns (a view without a
    figure fails); detail gives the figure pooled over those views."""
    mine = [r for r in rows if r["method"] == method]
    near, far = near_and_far(mine)
    checks = []
    for figure, label in (("sigma_mm", "sigma, as Fig. 10"), ("rms_mm", "RMS, bias included")):
        failing = [
            f"{view_name(r)} ({_worst_axis(r[figure])})"
            for r in near
            if not np.all(np.asarray(r[figure]) <= ERROR_TARGET_MM + 1e-12)
        ]
        worst = max((float(np.nanmax(r[figure])) for r in near if np.any(np.isfinite(r[figure]))), default=np.nan)
        checks.append(
            Check(
                f"<= {ERROR_TARGET_MM:g} mm per axis up to {NEAR_M:g} m ({label})",
                bool(near) and not failing,
                failing,
                f"worst {worst:.2f} mm over {len(near)} views",
            )
        )
    failing = [
        f"{view_name(r)} ({_count(r['found'])}/{_count(r['visible'])})"
        for r in near
        if r["found"] < r["visible"] - 1e-9
    ]
    share = pooled(near, "found", "visible")
    checks.append(
        Check(
            f"every visible crossing found up to {NEAR_M:g} m",
            bool(near) and not failing,
            failing,
            f"{100 * share:.1f} % pooled over {len(near)} views",
        )
    )
    failing = [
        f"{view_name(r)} ({100 * r['found'] / r['visible']:.1f} %)"
        for r in far
        if r["visible"] and r["found"] < FOUND_FAR_TARGET * r["visible"] - 1e-9
    ]
    share = pooled(far, "found", "visible")
    checks.append(
        Check(
            f">= {100 * FOUND_FAR_TARGET:.0f} % found at {FAR_M:g} m (per view)",
            bool(far) and not failing,
            failing,
            f"{100 * share:.1f} % pooled over {len(far)} views" if far else f"no view at {FAR_M:g} m",
        )
    )
    failing = [
        f"{view_name(r)} ({_count(r['false'])}/{_count(r['extracted'])} = {100 * r['false'] / r['extracted']:.1f} %)"
        for r in mine
        if r["extracted"] and r["false"] > FALSE_TARGET * r["extracted"] + 1e-9
    ]
    share = pooled(mine, "false", "extracted")
    checks.append(
        Check(
            f"<= {100 * FALSE_TARGET:g} % false (per view)",
            bool(mine) and not failing,
            failing,
            f"{100 * share:.2f} % pooled over {len(mine)} views",
        )
    )
    return checks


def beats_checks(rows: list[dict[str, Any]], method: str = "robust", reference: str = REFERENCE) -> list[Check]:
    """Does `method` beat `reference` on every view (same frames)? found: at least as many (more is
    impossible where both find all), false: at most as many (fewer is impossible at none), error: a
    common-subset RMS no higher on any axis (views without a common crossing are named in detail, not failed)."""
    theirs = {(r["distance_m"], r["angle_deg"]): r for r in rows if r["method"] == reference}
    candidates = [(r, theirs.get((r["distance_m"], r["angle_deg"]))) for r in rows if r["method"] == method]
    pairs: list[tuple[dict[str, Any], dict[str, Any]]] = [(m, o) for m, o in candidates if o is not None]
    found = [
        f"{view_name(m)} ({_count(m['found'])} vs {_count(o['found'])})" for m, o in pairs if m["found"] < o["found"]
    ]
    false = [
        f"{view_name(m)} ({_count(m['false'])} vs {_count(o['false'])})" for m, o in pairs if m["false"] > o["false"]
    ]
    error, uncompared = [], []
    for m, o in pairs:
        if m["common_n"] == 0:
            uncompared.append(view_name(m))
            continue
        worse = [
            f"{'XYZ'[a]} {m['common_rms_mm'][a]:.2f} vs {o['common_rms_mm'][a]:.2f} mm"
            for a in range(3)
            if not m["common_rms_mm"][a] <= o["common_rms_mm"][a]
        ]
        if worse:
            error.append(f"{view_name(m)} ({', '.join(worse)}; {_count(m['common_n'])} common)")
    n = len(pairs)
    compared = n - len(uncompared)
    return [
        Check("found (at least as many)", bool(pairs) and not found, found, f"{n - len(found)}/{n} views"),
        Check("false (at most as many)", bool(pairs) and not false, false, f"{n - len(false)}/{n} views"),
        Check(
            "error (common-subset RMS no higher on any axis)",
            compared > 0 and not error,
            error,
            f"{compared - len(error)}/{compared} views"
            + (f"; no common crossing, not compared: {', '.join(uncompared)}" if uncompared else ""),
        ),
    ]


def verdict(rows: list[dict[str, Any]], method: str = "robust", reference: str = REFERENCE) -> str:
    """The verdict block: the issue's targets for `method`, then whether it beats `reference` per view."""
    mine = [r for r in rows if r["method"] == method]
    seeds = max((int(r.get("seeds", 1)) for r in mine), default=1)
    lines = [f"Verdict for {method} ({len(mine)} views, {seeds} noise seed{'s' if seeds > 1 else ''} each):"]
    lines += [_check_line(c) for c in target_checks(rows, method)]
    lines.append(f"{method} beats {reference} on the same frames, per view:")
    lines += [_check_line(c) for c in beats_checks(rows, method, reference)]
    return "\n".join(lines)


def _check_line(check: Check) -> str:
    state = "met" if check.met else "NOT MET"
    text = f"- {check.name}: {state} ({check.detail})"
    return text + (f"; failing: {', '.join(check.failing)}" if check.failing else "")


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Like Fig. 10: sigma_X, sigma_Y, sigma_Z and found/visible against distance, one curve per angle,
    one row per method (paper, robust, robust without the stray light calibration). Drawn with OpenCV."""
    import cv2

    from cellctl.formats import write_png

    angles = sorted({r["angle_deg"] for r in rows})
    distances = sorted({r["distance_m"] for r in rows})
    panels = [("sigma X [mm]", 0, 12.0), ("sigma Y [mm]", 1, 12.0), ("sigma Z [mm]", 2, 12.0), ("found [%]", 3, 100.0)]
    cell_w, cell_h, left, top = 290, 220, 50, 52
    methods = list(dict.fromkeys(r["method"] for r in rows))
    image = np.full((top + len(methods) * (cell_h + 40) + 40, left + 4 * (cell_w + 50) + 20, 3), 255, np.uint8)
    colours = [
        tuple(
            int(c)
            for c in cv2.applyColorMap(
                np.array([[int(255 * i / max(len(angles) - 1, 1))]], np.uint8), cv2.COLORMAP_VIRIDIS
            )[0, 0]
        )
        for i in range(len(angles))
    ]
    x_lo, x_hi = min(distances) - 0.05, max(distances) + 0.05
    for row_index, method in enumerate(methods):
        for column, (label, axis, y_max) in enumerate(panels):
            x0 = left + column * (cell_w + 50)
            y0 = top + row_index * (cell_h + 40)
            cv2.rectangle(image, (x0, y0), (x0 + cell_w, y0 + cell_h), (0, 0, 0), 1)
            for tick in np.linspace(0, y_max, 5):
                y = int(y0 + cell_h - tick / y_max * cell_h)
                cv2.line(image, (x0, y), (x0 + cell_w, y), (225, 225, 225), 1)
                cv2.putText(image, f"{tick:g}", (x0 - 32, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
            for d in distances:
                x = int(x0 + (d - x_lo) / (x_hi - x_lo) * cell_w)
                cv2.putText(image, f"{d:.1f}", (x - 10, y0 + cell_h + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
            cv2.putText(image, f"{method}: {label}", (x0 + 5, y0 - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
            for angle, colour in zip(angles, colours, strict=True):
                mine = [r for r in rows if r["method"] == method and r["angle_deg"] == angle]
                mine.sort(key=lambda r: r["distance_m"])
                points = []
                for r in mine:
                    value = 100.0 * r["found"] / max(r["visible"], 1) if axis == 3 else float(r["sigma_mm"][axis])
                    if not np.isfinite(value):
                        continue
                    x = int(x0 + (r["distance_m"] - x_lo) / (x_hi - x_lo) * cell_w)
                    y = int(y0 + cell_h - min(value, y_max) / y_max * cell_h)
                    points.append((x, y))
                for p, q in zip(points, points[1:], strict=False):
                    cv2.line(image, p, q, colour, 2, cv2.LINE_AA)
                for p in points:
                    cv2.circle(image, p, 3, colour, -1, cv2.LINE_AA)
    legend_y = image.shape[0] - 18
    cv2.putText(image, "distance [m]; angle:", (left, legend_y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    for i, (angle, colour) in enumerate(zip(angles, colours, strict=True)):
        x = left + 180 + 70 * i
        cv2.line(image, (x, legend_y - 4), (x + 20, legend_y - 4), colour, 3)
        cv2.putText(image, f"{angle:.0f} deg", (x + 24, legend_y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    seeds = max(int(r.get("seeds", 1)) for r in rows)
    share = max((r.get("stray_share", 0.0) for r in rows if r["method"] == "robust"), default=0.0)
    title = (
        f"Simulated Fig. 10: 4 mm bars, {1000 * PITCH_M:.0f} mm pitch, wall 2 m behind, {FRAMES} frames averaged"
        + (f", {seeds} noise seeds" if seeds > 1 else "")
        + f"; robust removes the lens's {100 * share:.0f} % stray light"
    )
    cv2.putText(image, title, (left, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    write_png(path, image)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 distances x 3 angles instead of 6 x 6")
    parser.add_argument("--seeds", type=int, default=1, help="noise seeds per view, figures pooled (default 1)")
    parser.add_argument("--out", default=None, help="folder for extract_accuracy.md/.png (default: print only)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    distances, angles = (QUICK_DISTANCES_M, QUICK_ANGLES_DEG) if args.quick else (DISTANCES_M, ANGLES_DEG)
    started = time.perf_counter()
    rows = run(distances, angles, seeds=args.seeds)
    elapsed = time.perf_counter() - started
    print(summary(rows))
    print(verdict(rows))
    print(f"{len(distances) * len(angles)} views x {args.seeds} seeds x 3 methods in {elapsed:.0f} s")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        note = (
            "visible = unhidden and at least one apparent bar width inside the image border (clear_of_border); "
            "found = a point within 0.4 pitch of a visible crossing; false = a point near no crossing; "
            "sigma = empirical standard deviation of the differences to truth (Fig. 10), bias = their mean, "
            "RMS = their root mean square (bias included), camera frame; common = the crossings this method "
            "and the paper's (for the paper's rows: robust) both found in the same frame, and the errors on them"
        )
        if args.seeds > 1:
            note += (
                f"; {args.seeds} noise seeds per view: counts are means per seed, sigma, bias and RMS over all "
                "seeds' errors pooled"
            )
        text = "# Grid point accuracy (simulator, Fig. 9/10 set-up)\n\n" + note + "\n\n" + verdict(rows)
        text += "\n\n" + summary(rows) + "\n\n" + table(rows) + "\n"
        (out / "extract_accuracy.md").write_text(text)
        plot(rows, out / "extract_accuracy.png")
        print(f"wrote {out / 'extract_accuracy.md'} and {out / 'extract_accuracy.png'}")


if __name__ == "__main__":
    main()
