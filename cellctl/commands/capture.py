"""cellctl capture: one capture folder from a configured camera, for commissioning.

cellctl capture [--config FILE] [--set key=value]... [--camera NAME] [--frames N] --out DIR

Opens the camera as the daemon does (cellctl.cell.devices.camera_from_config: its operating mode,
exposure, accumulation and filters, each checked against the device's own entries), takes N
triggered frames (each accumulated on the device as the config's frames_averaged says, up to 32),
averages them and writes DIR as the scan step writes a capture: depth.png, intensity.png and
camera.json with the operating mode, its modulation and unambiguous range, the exposure, the
device's temperature and {model, firmware}. A setting the device refuses is one line, exit 2.
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "capture",
        help="one capture folder from a configured camera (commissioning)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from cellctl.cli import add_config_options

    add_config_options(parser, "cameras.0.operating_mode=Distance6000mm")
    parser.add_argument("--camera", metavar="NAME", help="the camera's name in the config (default: the first)")
    parser.add_argument("--frames", type=int, default=1, metavar="N", help="triggered frames averaged (default 1)")
    parser.add_argument("--out", required=True, metavar="DIR", help="the capture folder to write")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace
    from pathlib import Path

    from cellctl.cell.devices import calibrated_optics, camera_from_config, lens_optics, measured_distance_error
    from cellctl.cell.session import SessionStore
    from cellctl.config import load_config
    from cellctl.errors import ConfigError
    from cellctl.formats import write_capture

    if not 1 <= args.frames <= 1000:
        raise ConfigError(f"--frames must be between 1 and 1000, got {args.frames}")
    config = load_config(args.config, args.overrides)
    camera_config = config.camera(args.camera) if args.camera else config.cameras[0]
    name = camera_config.name
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if camera_config.driver == "sim" and not camera_config.address:
        index = config.cameras.index(camera_config)
        raise ConfigError(
            f"camera {name}: driver sim with no address: capture opens a Helios over GigE Vision; start the twin "
            f"(cellctl sim camera) and name it (--set cameras.{index}.address=127.0.0.1)"
        )
    print(f"opening {camera_config.name} at {camera_config.address or '(no address)'}", file=sys.stderr)
    with camera_from_config(camera_config) as camera:
        model = camera.model
        print(
            f"{camera.where}: {model.device_model or 'unknown model'}, {model.operating_mode or 'device mode'} "
            f"(range {model.range_m:.2f} m), exposure {model.exposure_us or 0:g} us",
            file=sys.stderr,
        )
        capture = camera.grab(out.name, args.frames)
        # the lens's optics as the scan step writes them: the calibrate recipe's, the config overriding
        measured = calibrated_optics(config, SessionStore(config.sessions.dir)).get(name, {})
        optics = lens_optics(camera_config, measured)
        camera_model = replace(
            capture.camera,
            stray_share=optics.get("stray_share"),
            psf_sigma_px=optics.get("psf_sigma_px"),
            halo_sigma_px=optics.get("halo_sigma_px"),
            distance_error=measured_distance_error(measured, f"calibration of {name}"),
        )
        capture = replace(capture, camera=camera_model)
        folder = write_capture(out, capture)
    valid = float((capture.depth_m == capture.depth_m).mean())
    print(
        f"wrote {folder} ({capture.camera.frames_averaged} frames averaged, {valid:.0%} of pixels measured)",
        file=sys.stderr,
    )
    return 0
