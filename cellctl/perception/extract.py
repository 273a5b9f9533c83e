"""The one entry point: extract_grid_points(depth, camera, pitch, method) -> GridPoints."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellctl.errors import FormatError
from cellctl.formats import CameraModel, valid_stray_share
from cellctl.perception.common import GridPoints, check_depth
from cellctl.perception.depth import corrected_depth

METHODS = ("robust", "paper")
POINTS = ("front", "mid")
# A given bar diameter against the measured width (check_bar_diameter): at most BAR_WIDER times it, at
# least 1 / BAR_NARROWER of it, where at least BAR_CHECK_WIDTHS crossing widths were fitted.
BAR_WIDER = 1.25
BAR_NARROWER = 2.2
BAR_CHECK_WIDTHS = 20


def resolve_stray_share(stray_share: float | None, camera: CameraModel) -> float:
    """The stray light share an extraction uses: the given one, else the camera's calibrated one, else 0."""
    if stray_share is not None:
        return float(stray_share)
    return float(camera.stray_share) if camera.stray_share is not None else 0.0


def extract_grid_points(
    depth_m: NDArray[Any],
    camera: CameraModel,
    pitch_m: float | None = None,
    method: str = "robust",
    bar_diameter_m: float | None = None,
    intensity: NDArray[Any] | None = None,
    point: str = "front",
    stray_share: float | None = None,
) -> GridPoints:
    """Grid points of the rebar mesh in one depth image.

    depth_m: (H, W) metres along the optical axis, NaN (or 0) = no measurement, H x W as the camera.
    pitch_m: the design pitch for the plausibility check; None estimates it from the image
        (GridPoints.pitch_estimated says so). bar_diameter_m: the bars' diameter; None measures
        their apparent width (robust) or assumes a tenth of the pitch (for point="mid" with the
        paper method). intensity: optional amplitude image, same size (the robust method uses it
        to reject mixed pixels). point: "front" (the front surface of the mesh at each crossing,
        the contract) or "mid" (the mesh's mid-surface, where the front and back bars touch: one
        bar diameter behind the front surface along the local normal). The robust method with an
        intensity image undoes the lens's mixing with the camera's measured optics (camera.json's
        psf_sigma_px, stray_share, halo_sigma_px, `cellctl optics`; cellctl.perception.lens.Lens),
        which otherwise makes bars read too far at range (+6 mm at 1 m through a 0.7 px lens);
        with the bar diameter given the per-pixel coverage model (depth.unmixed_depth), else the
        stray light only. stray_share: overrides camera.json's (0: no stray light removed).
        GridPoints.sigma_m: each point's standard uncertainty per axis where the method gives one.
    A valid image without a mesh gives an empty result with the reason; a malformed one raises
    FormatError.
    """
    if point not in POINTS:
        raise FormatError(f"unknown grid point kind {point!r}: expected one of {', '.join(POINTS)}")
    if method not in METHODS:
        raise FormatError(f"unknown extraction method {method!r}: expected one of {', '.join(METHODS)}")
    stray_share = resolve_stray_share(stray_share, camera)
    if not valid_stray_share(stray_share):
        raise FormatError(f"stray light share must be in [0, 0.5), got {stray_share!r}")
    for name, value in (("pitch", pitch_m), ("bar diameter", bar_diameter_m)):
        if value is not None and not (np.isfinite(value) and 0 < value < 10):
            raise FormatError(f"{name} must be a positive length in metres, got {value!r}")
    depth = check_depth(depth_m, camera)
    depth = corrected_depth(depth, camera)  # the camera's measured distance error, where camera.json has one
    if intensity is not None and np.asarray(intensity).shape[:2] != depth.shape:
        raise FormatError(f"intensity image is {np.asarray(intensity).shape[:2]}, expected {depth.shape} like depth")
    estimated = pitch_m is None
    far, near = float(np.fmax.reduce(depth, axis=None)), float(np.fmin.reduce(depth, axis=None))  # NaN ignored
    if not np.isfinite(far):
        return GridPoints.empty("depth image holds no measurement (all zero or NaN)", method, pitch_m, estimated)
    if far - near < 1e-4:
        return GridPoints.empty("depth image is flat: no mesh in front of a background", method, pitch_m, estimated)
    if method == "paper":
        from cellctl.perception.paper import extract_paper

        grid = extract_paper(depth, camera, pitch_m)
    else:
        from cellctl.perception.lens import Lens
        from cellctl.perception.robust import extract_robust

        grid = extract_robust(depth, camera, pitch_m, bar_diameter_m, intensity, Lens.of_camera(camera, stray_share))
        if bar_diameter_m is not None:
            check_bar_diameter(bar_diameter_m, grid.diagnostics)
    if point == "mid" and len(grid):
        from cellctl.perception.robust import local_normals

        diameter = bar_diameter_m or grid.diagnostics.get("bar_m") or 0.1 * (grid.pitch_m or 0.05)
        normals = local_normals(grid.points_m, 1.6 * (grid.pitch_m or 0.05))
        grid.points_m = grid.points_m - diameter * normals
        grid.diagnostics["point"] = "mid"
    return grid


def check_bar_diameter(bar_diameter_m: float, diagnostics: dict[str, Any]) -> None:
    """The given bar diameter against the width the bars measure (robust.apparent_bar_m): blur and mixed
    pixels widen a bar, never narrow it (4 mm bars read 4.1-5.1 mm in the demo's and the tests' captures,
    0.4-1.1 m), so a diameter over BAR_WIDER times the measured width, or under it by BAR_NARROWER, is a
    wrong one (hostile6 F13: 8 mm for 4 mm bars moved every point 24 mm): FormatError naming it."""
    apparent, count = diagnostics.get("bar_apparent_m", math.nan), diagnostics.get("bar_widths", 0)
    if count < BAR_CHECK_WIDTHS or not math.isfinite(apparent):
        return
    if bar_diameter_m > BAR_WIDER * apparent or bar_diameter_m < apparent / BAR_NARROWER:
        raise FormatError(
            f"bar diameter {bar_diameter_m * 1000:.1f} mm (--bar-diameter / mesh.bar_diameter_m) but the bars "
            f"measure {apparent * 1000:.1f} mm wide (median of {count} crossing widths; blur widens a bar, so "
            f"its diameter is {1 / BAR_NARROWER:.2f} to {BAR_WIDER:g} times that): check the diameter "
            "(a radius, or a nominal size?)"
        )
