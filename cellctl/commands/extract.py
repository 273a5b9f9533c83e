"""cellctl extract: rebar grid points from capture folders.

cellctl extract CAPTURE... [--pitch M] [--method robust|paper] [--bar-diameter M] [--point front|mid]
                [--stray-share F] [--json OUT] [--sigma OUT]
  -> {capture_name: [[x, y, z], ...]}: grid points in the camera frame, metres, on the front surface
     of the mesh at each crossing (--point mid: on its mid-surface, where the two layers of bars
     touch). The robust method undoes the lens's mixing with the optics in each capture's
     camera.json (stray_share, halo_sigma_px and, with --bar-diameter only, psf_sigma_px: `cellctl
     optics` measures them; a lens without them: 0.5 px, no stray light) and the capture's
     intensity image. --stray-share
     overrides camera.json's stray share (0: off). --sigma OUT: each point's standard uncertainty
     per camera axis, {capture_name: [[sx, sy, sz], ...]} in the points' order (m; an empty list
     where the method gives none). Progress goes to stderr; the JSON to OUT or else stdout.
"""

from __future__ import annotations

import argparse
import sys
import time


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "extract",
        help="grid points of the rebar mesh in capture folders",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("captures", nargs="+", metavar="CAPTURE", help="capture folder(s)")
    parser.add_argument("--pitch", type=float, metavar="M", help="design pitch in metres (else estimated)")
    parser.add_argument("--method", choices=("robust", "paper"), default="robust", help="default robust")
    parser.add_argument("--bar-diameter", type=float, metavar="M", help="bar diameter in metres (robust method)")
    parser.add_argument("--point", choices=("front", "mid"), default="front", help="front surface (default) or mid")
    parser.add_argument(
        "--stray-share",
        type=float,
        default=None,
        metavar="F",
        help="lens stray light share to remove (default: camera.json's stray_share, else 0; 0: off)",
    )
    parser.add_argument("--json", metavar="OUT", help="write the JSON result here (else printed on stdout)")
    parser.add_argument("--sigma", metavar="OUT", help="write each point's uncertainty per axis here (JSON)")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from cellctl.cli import emit_json
    from cellctl.errors import FormatError
    from cellctl.formats import read_capture, valid_stray_share
    from cellctl.perception import extract_grid_points
    from cellctl.perception.extract import resolve_stray_share

    for name, value in (("--pitch", args.pitch), ("--bar-diameter", args.bar_diameter)):
        if value is not None and not (0 < value < 10):
            raise FormatError(f"{name} must be a positive length in metres, got {value:g}")
    if args.stray_share is not None and not valid_stray_share(args.stray_share):
        raise FormatError(f"--stray-share must be a share in [0, 0.5), got {args.stray_share:g}")
    names = [Path(folder).resolve().name for folder in args.captures]
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise FormatError(f"captures share the name {duplicates[0]!r}: the result is keyed by the folder name")
    result: dict[str, list[list[float]]] = {}
    sigmas: dict[str, list[list[float]]] = {}
    for index, folder in enumerate(args.captures):
        capture = read_capture(folder)
        if index == 0 and args.method == "robust":  # after the first read: a user's mistake stays the only line
            print(f"stray light share: {_stray_note(args.stray_share, args.captures)}", file=sys.stderr)
        started = time.perf_counter()
        try:
            grid = extract_grid_points(
                capture.depth_m,
                capture.camera,
                args.pitch,
                args.method,
                args.bar_diameter,
                capture.intensity,
                args.point,
                args.stray_share,  # None: the capture's camera.json
            )
        except FormatError as error:  # the inputs were read: what the method refuses is this capture's
            raise FormatError(f"{folder}: {error}") from None
        elapsed_ms = 1000 * (time.perf_counter() - started)
        result[capture.name] = [[round(float(v), 6) for v in point] for point in grid.points_m]
        sigmas[capture.name] = [] if grid.sigma_m is None else [[round(float(v), 6) for v in s] for s in grid.sigma_m]
        pitch = f"{grid.pitch_m:.4f} m{' (estimated)' if grid.pitch_estimated else ''}" if grid.pitch_m else "unknown"
        note = f"; empty: {grid.reason}" if grid.reason else ""
        if (
            args.method == "robust"
            and capture.intensity is None
            and resolve_stray_share(args.stray_share, capture.camera)
        ):
            note += "; stray light not removed (no intensity.png)"
        print(
            f"{capture.name}: {len(grid)} grid points, pitch {pitch}, {args.method}, {elapsed_ms:.0f} ms{note}",
            file=sys.stderr,
        )
    if args.sigma:
        emit_json(sigmas, args.sigma)
    emit_json(result, args.json)
    return 0


def _stray_note(given: float | None, folders: list[str]) -> str:
    """Which stray light share the extraction removes and where it comes from (the captures' camera.json)."""
    from pathlib import Path

    from cellctl.formats import read_camera

    if given is not None:
        return f"{given:g} (--stray-share{': correction off' if given == 0 else ''})"
    # only the camera.json files (small); a missing one is left for read_capture to report in order
    cameras = [read_camera(Path(f) / "camera.json") for f in folders if (Path(f) / "camera.json").is_file()]
    shares = sorted({camera.stray_share for camera in cameras if camera.stray_share is not None})
    missing = sum(camera.stray_share is None for camera in cameras)
    if not shares:
        return "0 (no stray_share in camera.json: not corrected; measure it with `cellctl optics`)"
    note = f"{', '.join(f'{share:g}' for share in shares)} (camera.json"
    return note + (f"; {missing} of {len(cameras)} captures have none: 0 for those)" if missing else ")")
