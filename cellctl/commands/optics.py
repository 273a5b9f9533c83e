"""cellctl optics: the camera's optics measured from captures of the flat calibration checkerboard.

cellctl optics CAPTURE... [--target FILE] [--json OUT] [--distance-error OUT]
  -> {"psf_sigma_px", "psf_sigma_sd_px", "stray_share", "stray_share_sd", "halo_sigma_px"}
  --distance-error OUT -> {"distance_error": {"distance_m", "error_m", "sd_m"}}
CAPTURE: capture folders (depth.png, intensity.png, camera.json) of the checkerboard 0.3-2.5 m away (others left out),
a wall or anything else some way behind it; several distances pin the halo best. The keys are
camera.json keys: merged into a capture's camera.json (or the cell config's camera, which the
capture step writes into every camera.json) they are what extraction uses. psf_sigma_px: the lens
core's blur (sigma of a sampled Gaussian on the complex signal, px), from the amplitude image's
edge spread across the board's squares; stray_share and halo_sigma_px: the share of the light the
lens scatters into a wide halo and that halo's width (px), from how far the board's black squares'
depth is pulled toward what lies behind (cellctl.calibration.optics); distance_error: the depth's
error (measured minus true ray length, per 25 mm of distance: a ToF camera's "wiggling") against the
board's plane from its corners, which extraction subtracts: a table, so it goes to its own file
(--distance-error; the --json object holds the contract's scalar camera.json values only; the
calibrate step carries both into every later capture). *_sd: standard uncertainties.
The target: target.json in the folder holding the captures, else --target. This replaces the
session-based `cellctl stray` for the stray share. Progress goes to stderr; the JSON to OUT or stdout.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "optics",
        help="measure the camera's lens blur and stray light from checkerboard captures",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("captures", nargs="+", metavar="CAPTURE", help="capture folders of the checkerboard")
    parser.add_argument("--target", metavar="FILE", help="target.json (default: in the folder holding the captures)")
    parser.add_argument("--json", metavar="OUT", help="write the JSON result here (else printed on stdout)")
    parser.add_argument(
        "--distance-error",
        metavar="OUT",
        help='write the measured distance error table here ({"distance_error": ...}, a camera.json key)',
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from cellctl.calibration.optics import measure_optics
    from cellctl.cli import emit_json
    from cellctl.errors import FormatError
    from cellctl.formats import TargetSpec, read_capture, read_json

    folders = [Path(folder) for folder in args.captures]
    target_path = Path(args.target) if args.target else folders[0].parent / "target.json"
    if not target_path.is_file():
        raise FormatError(f"{target_path}: no target.json (give the checkerboard with --target FILE)")
    target = TargetSpec.from_dict(read_json(target_path, "target.json"), target_path)
    if target.kind != "checkerboard":
        raise FormatError(f"{target_path}: field 'kind' must be \"checkerboard\" for optics, got {target.kind!r}")
    folders = list(dict.fromkeys(folder.resolve() for folder in folders))  # a folder given twice counts once
    captures = [read_capture(folder) for folder in folders]
    # the result goes into one camera's camera.json: captures of another camera are refused
    first = captures[0].camera
    for folder, capture in zip(folders, captures, strict=True):
        camera = capture.camera
        if (camera.serial, camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy) != (
            first.serial,
            first.width,
            first.height,
            first.fx,
            first.fy,
            first.cx,
            first.cy,
        ):
            raise FormatError(
                f"{folder / 'camera.json'}: another camera than {folders[0] / 'camera.json'} (serial, image size "
                "or intrinsics differ): give the captures of one camera"
            )
    _refuse_copies(folders)  # after the camera check: a copy given another camera.json is named as that
    estimate = measure_optics(captures, target)
    for record in estimate.captures:
        print(
            f"{record.name}: board at {record.distance_m:.2f} m, {record.edges} edges, blur "
            f"{record.psf_sigma_px:.3f} px, stray share {100 * record.stray_share:.2f} %",
            file=sys.stderr,
        )
    keys = estimate.camera_keys()
    table_keys = {"distance_error": keys.pop("distance_error")} if "distance_error" in keys else None
    print(
        f"lens blur {keys['psf_sigma_px']:.3f} +- {keys['psf_sigma_sd_px']:.3f} px, stray share "
        f"{100 * keys['stray_share']:.2f} +- {100 * keys['stray_share_sd']:.2f} % in a halo of "
        f"{keys['halo_sigma_px']:g} px ({len(estimate.captures)} captures)",
        file=sys.stderr,
    )
    if estimate.distance_error is not None:
        table = estimate.distance_error
        print(
            f"distance error {1000 * min(e for _, e, _ in table):+.2f} to {1000 * max(e for _, e, _ in table):+.2f} mm "
            f"over {table[0][0]:.2f}-{table[-1][0]:.2f} m ({len(table)} rows)"
            + ("" if args.distance_error else "; --distance-error OUT writes it"),
            file=sys.stderr,
        )
    if args.distance_error:
        if table_keys is None:
            raise FormatError("--distance-error: the captures cover fewer than two distances: no table measured")
        emit_json(table_keys, args.distance_error)
    emit_json(keys, args.json)
    return 0


def _refuse_copies(folders: list[Path]) -> None:
    """A capture copied under another name (the same depth.png bytes) would count twice and shrink every
    sd: refused, naming both folders (FormatError)."""
    import hashlib

    from cellctl.errors import FormatError

    seen: dict[str, Path] = {}
    for folder in folders:
        depth = folder / "depth.png"
        if not depth.is_file():
            continue  # read_capture names it
        digest = hashlib.sha256(depth.read_bytes()).hexdigest()
        if digest in seen:
            raise FormatError(
                f"{depth}: the same bytes as {seen[digest] / 'depth.png'} (a copied capture would count twice): "
                "give each capture once"
            )
        seen[digest] = folder
