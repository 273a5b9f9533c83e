"""Grid point accuracy for drawn lenses, with the optics `cellctl optics` measures and without (issue 17).

Each draw gives the simulated camera a lens: core blur 0.3-0.9 px, stray share 0-5 % in a halo of
10-40 px, modulation 15-50 MHz (its unambiguous range c / 2f in camera.json, as the camera's mode
gives it), and per view a backdrop inside that range (2 m behind the mesh, nearer where the range
is short, Draw.backdrop_m: a cell picks the mode that holds its scene). With that lens it renders
the checkerboard set a cell calibrates with (BOARD_VIEWS, a wall 1 m behind the board), measures its optics from those
captures alone (cellctl.calibration.optics, what `cellctl optics` runs) and renders the Fig. 9/10
mesh (13 x 12 crossings of 4 mm bars at 50 mm) at every view. Every view is extracted three ways:
"robust, measured" with the measured optics in camera.json, "robust, defaults" with none (a lens
not measured: 0.5 px, no stray light removed) and the paper's method; scored against truth as in
bench.accuracy_extract (camera frame; visible, found, false as there). Pixels are integrated over
SAMPLES x SAMPLES sub-pixel rays (the renderer's default 5 x 5 quantises an edge pixel's coverage
to 0.2 px, which at 1 m moves a bar pixel's depth by ~1 mm; a sensor integrates continuously).

    .venv/bin/python -m bench.accuracy_optics [--draws N] [--seed S] [--quick] [--out docs]

Writes docs/extract_optics.md (the draws, the issue's targets checked per draw, a table pooled per
distance and one per view) and docs/extract_optics.png. The draws and their seeds are in the
table; nothing is tuned per view.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import pickle
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.accuracy_extract import BAR_M, FRAMES, PITCH_M, View, clear_of_border, detected_in_image, paper_scene
from cellctl.formats import atomic_write_bytes

DISTANCES_M = (0.4, 0.6, 0.8, 1.0, 1.3, 1.4)
ANGLES_DEG = (0, 25, 50)
QUICK_DISTANCES_M = (0.6, 1.0, 1.4)
QUICK_ANGLES_DEG = (0, 35)
BOARD_VIEWS = ((0.5, 10.0), (0.6, -20.0), (0.9, 15.0), (0.9, -5.0), (1.3, 20.0), (1.5, -10.0))
BOARD_BACKDROP_M = 1.0
SAMPLES = 9
DRAWS = 8
MEASURED, DEFAULTS, PAPER = "robust, measured", "robust, defaults", "paper"
METHODS = (MEASURED, DEFAULTS, PAPER)
# the targets
NEAR_M, FAR_FROM_M = 1.0, 1.3
BIAS_TARGET_MM, RMS_NEAR_MM, RMS_FAR_MM = 0.5, 1.5, 4.0
FOUND_NEAR, FALSE_NEAR, FOUND_FAR, FALSE_FAR = 0.995, 0.005, 0.9, 0.01
SPEED_OF_LIGHT_M_S = 299_792_458.0
MESH_HALF_WIDTH_M = 0.35  # the mesh's half diagonal, about
MIN_BACKDROP_M = 0.3
# the Helios-like camera's half diagonal field of view (640 x 480 px, f 570 px): 35 deg
FIELD_HALF_DIAGONAL_RAD = math.atan(math.hypot(320.0, 240.0) / 570.0)


@dataclass(frozen=True)
class Draw:
    """One lens and its backdrop, drawn (seed: the draw's renders)."""

    index: int
    seed: int
    psf_sigma_px: float
    stray_share: float
    halo_sigma_px: float
    modulation_hz: float

    @property
    def range_m(self) -> float:
        return SPEED_OF_LIGHT_M_S / (2.0 * self.modulation_hz)

    def backdrop_m(self, distance_m: float, angle_deg: float) -> float:
        """The wall behind the mesh for one view: 2 m, or nearer so that the wall stays within 95 % of
        the range over the whole field of view (a cell picks its mode so that what it sees is in range:
        beyond it the image's corners fold to a few cm and look nearer than the mesh); where no wall
        distance does that (steep views: the far side of the wall runs out of any short mode), so that
        the wall seen through the mesh (up to MESH_HALF_WIDTH_M off its centre) stays within it, and the
        image's far side may fold; at least MIN_BACKDROP_M."""

        def fits(steepest_rad: float) -> float:
            # the camera stands distance cos(angle) off the mesh's plane; a ray at `steepest` to the
            # plane's normal meets the wall (camera-to-wall distance) / cos(steepest) away
            reach = 0.95 * self.range_m * math.cos(min(steepest_rad, 1.4))
            return reach - distance_m * math.cos(math.radians(angle_deg))

        corner = math.radians(angle_deg) + FIELD_HALF_DIAGONAL_RAD
        whole_view = fits(corner)
        if corner < 1.4 and whole_view >= MIN_BACKDROP_M:  # past 80 deg the wall runs out of range
            return float(min(whole_view, 2.0))
        behind_mesh = fits(math.radians(angle_deg) + math.atan(MESH_HALF_WIDTH_M / distance_m))
        return float(np.clip(behind_mesh, MIN_BACKDROP_M, 2.0))

    def physics(self) -> dict[str, Any]:
        return {
            "psf_sigma_px": self.psf_sigma_px,
            "stray_fraction": self.stray_share,
            "stray_sigma_px": self.halo_sigma_px,
            "modulation_hz": self.modulation_hz,
            "samples": SAMPLES,
        }


def draw_lenses(count: int, seed: int) -> list[Draw]:
    """count lenses drawn uniformly from the issue's ranges."""
    rng = np.random.default_rng(seed)
    draws = []
    for index in range(count):
        psf, share, halo, mhz = rng.uniform([0.3, 0.0, 10.0, 15.0], [0.9, 0.05, 40.0, 50.0])
        draws.append(Draw(index, seed * 1000 + index, float(psf), float(share), float(halo), float(mhz) * 1e6))
    return draws


def cached(cache: Path | None, name: str, make: Any) -> Any:
    """make(), or its pickle in cache (renders only: the method always runs afresh) when one is there."""
    if cache is None:
        return make()
    path = cache / f"{name}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    value = make()
    cache.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, pickle.dumps(value))
    return value


def measure(draw: Draw, camera: Any, log: Any = print, cache: Path | None = None) -> dict[str, Any]:
    """The draw's lens as cellctl optics measures it from the rendered checkerboard set."""
    from cellctl.calibration.optics import measure_optics
    from drivers.sim.render import render_capture
    from drivers.sim.scenes import CHECKERBOARD_A1, scene_by_name

    def render() -> list[Any]:
        scene = scene_by_name("checkerboard", background_m=BOARD_BACKDROP_M)
        rng = np.random.default_rng(draw.seed)
        return [
            render_capture(
                scene, camera, scene.camera_pose(d, a), f"{k:02d}", frames=FRAMES, rng=rng, **draw.physics()
            )[0]
            for k, (d, a) in enumerate(BOARD_VIEWS)
        ]

    captures = cached(cache, f"board_{draw.seed}_{FRAMES}_{SAMPLES}", render)
    return measure_optics(captures, CHECKERBOARD_A1).camera_keys()


def render_view(draw: Draw, scene: Any, camera: Any, distance_m: float, angle_deg: float, seed: int) -> View:
    """One mesh view with the draw's lens; truth as bench.accuracy_extract.render_view."""
    from cellctl.geometry import apply_transform, invert_transform
    from drivers.sim.render import render_frame

    pose = scene.camera_pose(distance_m, angle_deg)
    frame = render_frame(scene, camera, pose, frames=FRAMES, rng=np.random.default_rng(seed), **draw.physics())
    mesh = scene.mesh
    crossings = apply_transform(invert_transform(pose), mesh.grid_points_world())
    seen = {tuple(index) for index in np.asarray(frame.truth["grid_indices"]).tolist()}
    visible = np.array([tuple(index) in seen for index in mesh.grid_indices().tolist()], bool)
    visible &= clear_of_border(crossings, camera, mesh.bar_diameter_m)
    return View(distance_m, angle_deg, frame.depth_m, frame.intensity, crossings, visible)


def evaluate(view: View, cameras: dict[str, Any]) -> list[dict[str, Any]]:
    """The three extractions of one view, scored; each row also holds its errors and the paper's on
    the crossings both found (common_mm: RMS per axis of each)."""
    from cellctl.perception import extract_grid_points
    from cellctl.perception.scoring import common_crossings, rms_mm, score

    rows: list[dict[str, Any]] = []
    scores: dict[str, Any] = {}
    for method in METHODS:
        camera = cameras[method]
        started = time.perf_counter()
        grid = extract_grid_points(
            view.depth_m, camera, PITCH_M, "paper" if method == PAPER else "robust", BAR_M, view.intensity
        )
        ms = 1000 * (time.perf_counter() - started)
        result = score(grid.points_m, view.crossings_m, view.visible)
        scores[method] = result
        rows.append(
            {
                "distance_m": view.distance_m,
                "angle_deg": view.angle_deg,
                "method": method,
                "found": result.found,
                "visible": result.visible,
                "false": result.false,
                "extracted": result.extracted,
                "detected": detected_in_image(grid.pixels, view, camera),
                "bias_mm": result.bias_mm,
                "rms_mm": result.rms_mm,
                "sigma_mm": result.sigma_mm,
                "errors_m": result.errors_m,
                "ms": ms,
            }
        )
    for row in rows:
        if row["method"] == PAPER:
            continue
        common = common_crossings(scores[row["method"]], scores[PAPER])
        row["common_n"] = len(common)
        row["common_rms_mm"] = rms_mm(scores[row["method"]].errors_at(common))
        row["paper_common_rms_mm"] = rms_mm(scores[PAPER].errors_at(common))
    return rows


def run(
    draws: list[Draw],
    distances: tuple[float, ...] = DISTANCES_M,
    angles: tuple[float, ...] = ANGLES_DEG,
    log: Any = print,
    cache: Path | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Every draw: its measured optics (one record each) and every view's three rows (renders kept in
    cache when given, for development: the published tables are run without)."""
    from drivers.sim.optics import helios_camera_model

    records, rows = [], []
    for draw in draws:
        started = time.perf_counter()
        camera = dataclasses.replace(helios_camera_model(), unambiguous_range_m=draw.range_m)
        measured = measure(draw, camera, log, cache)
        records.append({"draw": draw, "measured": measured})
        optics: dict[str, Any] = {k: measured[k] for k in ("psf_sigma_px", "stray_share", "halo_sigma_px")}
        if "distance_error" in measured:  # camera.json's object of columns as CameraModel holds it: rows
            table = measured["distance_error"]
            optics["distance_error"] = tuple(zip(table["distance_m"], table["error_m"], table["sd_m"], strict=True))
        cameras = {MEASURED: dataclasses.replace(camera, **optics), DEFAULTS: camera, PAPER: camera}
        scenes: dict[float, Any] = {}
        log(
            f"draw {draw.index} (seed {draw.seed}): blur {draw.psf_sigma_px:.2f} px, stray "
            f"{100 * draw.stray_share:.1f} % in {draw.halo_sigma_px:.0f} px, {draw.modulation_hz / 1e6:.0f} MHz "
            f"(range {draw.range_m:.2f} m) -> measured blur "
            f"{measured['psf_sigma_px']:.3f} px, stray {100 * measured['stray_share']:.2f} % in "
            f"{measured['halo_sigma_px']:g} px"
        )
        for i, distance in enumerate(distances):
            for j, angle in enumerate(angles):
                backdrop = round(draw.backdrop_m(distance, angle), 2)
                if backdrop not in scenes:
                    scenes[backdrop] = paper_scene(background_m=backdrop)
                scene = scenes[backdrop]
                seed = draw.seed + 100 * i + j + 1
                view = cached(
                    cache,
                    f"view_{seed}_{distance}_{angle}_{backdrop}_{FRAMES}_{SAMPLES}",
                    lambda: render_view(draw, scene, camera, distance, angle, seed),  # noqa: B023
                )
                for row in evaluate(view, cameras):
                    row.update(draw=draw.index, backdrop_m=backdrop)
                    rows.append(row)
        log(f"   ({time.perf_counter() - started:.0f} s)")
    return records, rows


def _fmt(values: Any, digits: int = 1) -> str:
    return " / ".join(f"{v:.{digits}f}" if np.isfinite(v) else "-" for v in np.asarray(values, float))


def _share(rows: list[dict[str, Any]], part: str, whole: str) -> float:
    return float(sum(r[part] for r in rows) / max(sum(r[whole] for r in rows), 1))


def _label(row: dict[str, Any]) -> str:
    return f"{row['distance_m']:.1f} m {row['angle_deg']:.0f} deg"


def checks(rows: list[dict[str, Any]], method: str) -> list[tuple[str, bool, list[str]]]:
    """The issue's targets for one method on one draw's rows: (target, met, failing views)."""
    mine = [r for r in rows if r["method"] == method]
    near = [r for r in mine if r["distance_m"] <= NEAR_M + 1e-9]
    far = [r for r in mine if r["distance_m"] >= FAR_FROM_M - 1e-9]
    out = []

    def check(name: str, subset: list[dict[str, Any]], fails: Any, show: Any) -> None:
        failing = [f"{_label(r)} ({show(r)})" for r in subset if fails(r)]
        out.append((name, bool(subset) and not failing, failing))

    def axes_ok(values: Any, limit: float) -> bool:
        return bool(np.all(np.abs(np.asarray(values, float)) <= limit + 1e-12))

    check(
        f"|mean| <= {BIAS_TARGET_MM} mm per axis up to {NEAR_M:g} m",
        near,
        lambda r: not axes_ok(r["bias_mm"], BIAS_TARGET_MM),
        lambda r: _fmt(r["bias_mm"], 2),
    )
    check(
        f"RMS <= {RMS_NEAR_MM} mm per axis up to {NEAR_M:g} m",
        near,
        lambda r: not axes_ok(r["rms_mm"], RMS_NEAR_MM),
        lambda r: _fmt(r["rms_mm"]),
    )
    check(
        f">= {100 * FOUND_NEAR:g} % found up to {NEAR_M:g} m",
        near,
        lambda r: r["found"] < FOUND_NEAR * r["visible"],
        lambda r: f"{r['found']}/{r['visible']}",
    )
    check(
        f"<= {100 * FALSE_NEAR:g} % false up to {NEAR_M:g} m",
        near,
        lambda r: r["false"] > FALSE_NEAR * max(r["extracted"], 1),
        lambda r: f"{r['false']}/{r['extracted']}",
    )
    check(
        f">= {100 * FOUND_FAR:g} % found at {FAR_FROM_M:g}-1.4 m",
        far,
        lambda r: r["found"] < FOUND_FAR * r["visible"],
        lambda r: f"{r['found']}/{r['visible']}",
    )
    check(
        f"<= {100 * FALSE_FAR:g} % false at {FAR_FROM_M:g}-1.4 m",
        far,
        lambda r: r["false"] > FALSE_FAR * max(r["extracted"], 1),
        lambda r: f"{r['false']}/{r['extracted']}",
    )
    check(
        f"RMS <= {RMS_FAR_MM} mm per axis at {FAR_FROM_M:g}-1.4 m",
        far,
        lambda r: not axes_ok(r["rms_mm"], RMS_FAR_MM),
        lambda r: _fmt(r["rms_mm"]),
    )
    check(
        "common-subset RMS below the paper's on every view (every axis)",
        mine,
        lambda r: (
            r["common_n"] > 0 and bool(np.any(np.asarray(r["common_rms_mm"]) > np.asarray(r["paper_common_rms_mm"])))
        ),
        lambda r: f"{_fmt(r['common_rms_mm'])} vs {_fmt(r['paper_common_rms_mm'])}",
    )
    return out


FAILURE_CODES = ("b", "r", "f", "x", "f", "x", "r", "p")  # checks()' targets, in order: one letter each


def failure_table(rows: list[dict[str, Any]], method: str) -> str:
    """Per view (rows) and draw (columns), the issue's targets the view misses: b |mean| > 0.5 mm,
    r RMS over its limit, f too few found, x too many false, p not better than the paper's
    on the crossings both find; "ok" where it meets them all."""
    draws = list(dict.fromkeys(r["draw"] for r in rows))
    views = list(dict.fromkeys((r["distance_m"], r["angle_deg"]) for r in rows))
    failing: dict[tuple[int, str], set[str]] = {}
    for draw in draws:
        for code, (_, _, labels) in zip(
            FAILURE_CODES, checks([r for r in rows if r["draw"] == draw], method), strict=True
        ):
            for label in labels:
                failing.setdefault((draw, label.split(" (")[0]), set()).add(code)
    lines = ["| view | " + " | ".join(f"draw {d}" for d in draws) + " |", "|---|" + "---|" * len(draws)]
    for distance, angle in views:
        label = f"{distance:.1f} m {angle:.0f} deg"
        cells = ["".join(c for c in "brfxp" if c in failing.get((d, label), set())) or "ok" for d in draws]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pooled_table(rows: list[dict[str, Any]]) -> str:
    """Per method and distance, over all draws and angles: shares found and false, bias and RMS per axis
    (errors pooled), and the worst view's |bias| and RMS."""
    lines = [
        "| method | distance m | found % | false % | bias X / Y / Z mm | RMS X / Y / Z mm | worst view |bias| mm "
        "| worst view RMS mm |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for method in METHODS:
        for distance in dict.fromkeys(r["distance_m"] for r in rows):
            subset = [r for r in rows if r["method"] == method and r["distance_m"] == distance]
            errors = np.concatenate([r["errors_m"].reshape(-1, 3) for r in subset]) * 1000
            bias = errors.mean(axis=0) if len(errors) else np.full(3, np.nan)
            rms = np.sqrt((errors**2).mean(axis=0)) if len(errors) else np.full(3, np.nan)
            worst_bias = max((float(np.nanmax(np.abs(r["bias_mm"]))) for r in subset if r["found"]), default=np.nan)
            worst_rms = max((float(np.nanmax(r["rms_mm"])) for r in subset if r["found"]), default=np.nan)
            lines.append(
                f"| {method} | {distance:.1f} | {100 * _share(subset, 'found', 'visible'):.1f} "
                f"| {100 * _share(subset, 'false', 'extracted'):.2f} | {_fmt(bias, 2)} | {_fmt(rms)} "
                f"| {worst_bias:.2f} | {worst_rms:.1f} |"
            )
    return "\n".join(lines)


def view_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| draw | distance m | angle deg | backdrop m | method | found / visible | false | bias X / Y / Z mm "
        "| RMS X / Y / Z mm | common | common RMS X / Y / Z mm (paper's) | ms |",
        "|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        common = (
            f"{r['common_n']} | {_fmt(r['common_rms_mm'])} ({_fmt(r['paper_common_rms_mm'])})"
            if "common_n" in r
            else "- | -"
        )
        lines.append(
            f"| {r['draw']} | {r['distance_m']:.1f} | {r['angle_deg']:.0f} | {r['backdrop_m']:.2f} | {r['method']} "
            f"| {r['found']} / {r['visible']} | {r['false']} | {_fmt(r['bias_mm'], 2)} | {_fmt(r['rms_mm'])} "
            f"| {common} | {r['ms']:.0f} |"
        )
    return "\n".join(lines)


def report(records: list[dict[str, Any]], rows: list[dict[str, Any]], seed: int) -> str:
    out = [
        "# Grid point accuracy for drawn lenses: measured optics against defaults (issue 17)",
        "",
        f"`python -m bench.accuracy_optics` (seed {seed}): see the module's docstring for the set-up. Each draw's "
        "checkerboard set is measured by cellctl.calibration.optics (what `cellctl optics` runs); "
        f'"{MEASURED}" extracts with those keys in camera.json, "{DEFAULTS}" without them (0.5 px, no stray '
        f'light removed), "{PAPER}" is the paper\'s method. {FRAMES} frames averaged per view, '
        f"{SAMPLES} x {SAMPLES} sub-pixel rays per pixel. Errors in the camera frame against truth.",
        "",
        "| draw | seed | blur px (measured) | stray % (measured) | halo px (measured) | MHz | range m |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for record in records:
        d, m = record["draw"], record["measured"]
        out.append(
            f"| {d.index} | {d.seed} | {d.psf_sigma_px:.2f} ({m['psf_sigma_px']:.3f} +- {m['psf_sigma_sd_px']:.3f}) "
            f"| {100 * d.stray_share:.2f} ({100 * m['stray_share']:.2f} +- {100 * m['stray_share_sd']:.2f}) "
            f"| {d.halo_sigma_px:.0f} ({m['halo_sigma_px']:g}) | {d.modulation_hz / 1e6:.0f} | {d.range_m:.2f} |"
        )
    out += ["", "## The issue's targets, per draw", ""]
    for method in (MEASURED, DEFAULTS):
        out.append(f"{method}:")
        for name, _, _ in checks([r for r in rows if r["draw"] == records[0]["draw"].index], method):
            met = [
                rec["draw"].index
                for rec in records
                if dict((c[0], c[1]) for c in checks([r for r in rows if r["draw"] == rec["draw"].index], method))[name]
            ]
            failing = []
            for rec in records:
                for c_name, ok, views in checks([r for r in rows if r["draw"] == rec["draw"].index], method):
                    if c_name == name and not ok:
                        failing.append(
                            f"draw {rec['draw'].index}: " + ", ".join(views[:4]) + (" ..." if len(views) > 4 else "")
                        )
            out.append(
                f"- {name}: met in {len(met)}/{len(records)} draws"
                + (f"; failing {'; '.join(failing)}" if failing else "")
            )
        out.append("")
    out += [
        f"## Failing targets per view and draw ({MEASURED})",
        "",
        "b |mean| > 0.5 mm on an axis; r RMS over 1.5 mm (4 mm at 1.3-1.4 m); f found under 99.5 % (90 %); "
        "x false over 0.5 % (1 %); p not more accurate than the paper's method on the crossings both find.",
        "",
        failure_table(rows, MEASURED),
        "",
    ]
    out += ["## Pooled over draws and angles", "", pooled_table(rows), "", "## Every view", "", view_table(rows), ""]
    return "\n".join(out)


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Every view of every draw: mean Z error, RMS Z and found share against distance, one colour per
    method (the target band shaded). Drawn with OpenCV."""
    import cv2

    from cellctl.formats import write_png

    panels = [("mean Z error [mm]", -6.0, 14.0), ("RMS Z [mm]", 0.0, 14.0), ("found [%]", 0.0, 100.0)]
    colours = {MEASURED: (200, 90, 20), DEFAULTS: (20, 130, 240), PAPER: (140, 140, 140)}
    offsets = {MEASURED: -6, DEFAULTS: 0, PAPER: 6}
    distances = sorted({r["distance_m"] for r in rows})
    cell_w, cell_h, left, top = 360, 260, 50, 50
    image = np.full((top + cell_h + 70, left + 3 * (cell_w + 55), 3), 255, np.uint8)
    x_lo, x_hi = min(distances) - 0.1, max(distances) + 0.1
    font = cv2.FONT_HERSHEY_SIMPLEX
    for column, (label, y_lo, y_hi) in enumerate(panels):
        x0, y0 = left + column * (cell_w + 55), top

        def y_of(value: float, y0: int = y0, y_lo: float = y_lo, y_hi: float = y_hi) -> int:
            return int(y0 + cell_h - (np.clip(value, y_lo, y_hi) - y_lo) / (y_hi - y_lo) * cell_h)

        if column == 0:
            cv2.rectangle(image, (x0, y_of(BIAS_TARGET_MM)), (x0 + cell_w, y_of(-BIAS_TARGET_MM)), (200, 240, 200), -1)
        cv2.rectangle(image, (x0, y0), (x0 + cell_w, y0 + cell_h), (0, 0, 0), 1)
        for tick in np.linspace(y_lo, y_hi, 6):
            cv2.line(image, (x0, y_of(tick)), (x0 + cell_w, y_of(tick)), (225, 225, 225), 1)
            cv2.putText(image, f"{tick:g}", (x0 - 34, y_of(tick) + 4), font, 0.35, (0, 0, 0), 1)
        for d in distances:
            x = int(x0 + (d - x_lo) / (x_hi - x_lo) * cell_w)
            cv2.putText(image, f"{d:.1f}", (x - 10, y0 + cell_h + 14), font, 0.35, (0, 0, 0), 1)
        cv2.putText(image, label, (x0 + 5, y0 - 8), font, 0.45, (0, 0, 0), 1)
        for r in rows:
            value = (
                float(r["bias_mm"][2]),
                float(r["rms_mm"][2]),
                100.0 * r["found"] / max(r["visible"], 1),
            )[column]
            if not np.isfinite(value):
                continue
            x = int(x0 + (r["distance_m"] - x_lo) / (x_hi - x_lo) * cell_w) + offsets[r["method"]]
            cv2.circle(image, (x, y_of(value)), 3, colours[r["method"]], -1, cv2.LINE_AA)
    legend_y = image.shape[0] - 16
    cv2.putText(image, "distance [m]; method:", (left, legend_y), font, 0.45, (0, 0, 0), 1)
    for i, method in enumerate(METHODS):
        x = left + 200 + 190 * i
        cv2.circle(image, (x, legend_y - 4), 5, colours[method], -1, cv2.LINE_AA)
        cv2.putText(image, method, (x + 10, legend_y), font, 0.45, (0, 0, 0), 1)
    title = "Drawn lenses (blur 0.3-0.9 px, stray 0-5 % in 10-40 px, 15-50 MHz): every view of every draw"
    cv2.putText(image, title, (left, 22), font, 0.55, (0, 0, 0), 1)
    write_png(path, image)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=DRAWS)
    parser.add_argument("--seed", type=int, default=17)
    parser.add_argument("--quick", action="store_true", help=f"views at {QUICK_DISTANCES_M} m, {QUICK_ANGLES_DEG} deg")
    parser.add_argument("--out", default="docs", help="folder for extract_optics.md and .png")
    parser.add_argument("--only", type=int, nargs="*", help="these draws only (development)")
    parser.add_argument(
        "--cache",
        type=Path,
        help="keep the renders here and reuse them (development; the key is the draw, view and frames, not the "
        "simulator's code: empty it after a change to drivers/sim)",
    )
    args = parser.parse_args(argv)
    distances, angles = (QUICK_DISTANCES_M, QUICK_ANGLES_DEG) if args.quick else (DISTANCES_M, ANGLES_DEG)
    draws = [d for d in draw_lenses(args.draws, args.seed) if not args.only or d.index in args.only]
    records, rows = run(draws, distances, angles, cache=args.cache)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    text = report(records, rows, args.seed)
    atomic_write_bytes(out / "extract_optics.md", text.encode())
    plot(rows, out / "extract_optics.png")
    print(text.split("## Every view")[0])
    print(f"wrote {out / 'extract_optics.md'} and {out / 'extract_optics.png'}")


if __name__ == "__main__":
    main()
