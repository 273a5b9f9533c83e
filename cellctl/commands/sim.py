"""`cellctl sim render|robot|camera|plc`: the simulated world.

`sim render` writes a simulated Helios capture and its truth; `sim robot` and `sim camera` serve the
robot and camera twins; `sim plc` plays the PLC against a running daemon. Each sub-command is one
function in SUBCOMMANDS below that adds its parser and sets its own handler.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from drivers.plc.twin import PlcTwin
    from drivers.sim.scenes import Scene


def _register_render(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    render = sub.add_parser(
        "render",
        help="render a simulated ToF capture folder (depth.png, intensity.png, camera.json) and its truth",
        description="Render a simulated Helios capture of a scene. The ground truth goes beside the capture "
        "folder as DIR.truth.json, never inside it.",
    )
    render.add_argument(
        "--scene",
        required=True,
        help="scene name (mesh_planar, mesh_curved, spheres, checkerboard, charuco, mixed_pixel) or a scene YAML file",
    )
    render.add_argument("--out", required=True, type=Path, help="capture folder to write")
    render.add_argument("--distance", type=float, help="camera distance to the scene's subject, m (scene default)")
    render.add_argument("--angle", type=float, default=0.0, help="viewing angle about the subject's y axis, degrees")
    render.add_argument("--frames", type=int, default=1, help="frames averaged (default 1)")
    render.add_argument("--seed", type=int, help="noise seed (default: random)")
    render.add_argument("--background", type=float, help="backdrop distance behind the subject, m")
    render.add_argument("--distortion", action="store_true", help="render through the Helios-like lens distortion")
    render.add_argument(
        "--no-noise", action="store_true", help="an ideal camera: no noise and no systematic residuals (for checks)"
    )
    render.add_argument(
        "--preview", action="store_true", help="also write DIR.preview.png: false-colour depth beside the intensity"
    )
    render.set_defaults(handler=run_render)


def _register_robot(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    robot = sub.add_parser(
        "robot",
        help="run the robot twin: the IRC5's socket server protocol (drivers/robot/PROTOCOL.md) on TCP",
        description="Serve the simulated IRB 4600 controller on HOST:PORT until interrupted.",
    )
    robot.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    robot.add_argument("--port", type=int, default=1025, help="TCP port (default 1025, as the RAPID server)")
    robot.add_argument("--time-scale", type=float, default=1.0, help="1 = real robot time, 0 = instant moves")
    robot.add_argument("--noise-mm", type=float, default=0.03, help="reported-vs-physical pose error sigma, mm")
    robot.add_argument("--seed", type=int, default=1, help="noise seed")
    robot.add_argument(
        "--home", type=Path, help="the controller's disk (HOME:): the folder LOADMOD reads RAPID modules from"
    )
    robot.set_defaults(handler=run_robot)


def run_robot(args: argparse.Namespace) -> int:
    from cellctl.errors import ConfigError
    from drivers.robot.twin import serve

    if not (0 <= args.port <= 65535 and 0 <= args.time_scale < float("inf") and 0 <= args.noise_mm < float("inf")):
        raise ConfigError("--port must be 0..65535, --time-scale and --noise-mm finite and >= 0")
    if args.home is not None and not args.home.is_dir():
        raise ConfigError(f"--home {args.home}: not a folder")
    try:
        return serve(
            args.host, args.port, time_scale=args.time_scale, noise_mm=args.noise_mm, seed=args.seed, home=args.home
        )
    except OSError as error:
        raise ConfigError(f"cannot serve the robot twin on {args.host}:{args.port}: {error.strerror}") from None


def _register_camera(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from drivers.camera.cli import register_camera  # standard library only: the twin's argument parser

    register_camera(sub)


def _register_plc(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    plc = sub.add_parser(
        "plc",
        help="play the cell's PLC against a running daemon: heartbeat, a command, the state it publishes",
        description="A simulated PLC (Modbus client): beats the heartbeat register, writes --recipe and "
        "--command, and prints the cell's input registers as they change.",
    )
    plc.add_argument("--host", default="127.0.0.1", help="the daemon's Modbus TCP address (default 127.0.0.1)")
    plc.add_argument("--port", type=int, default=5020, help="its port (default 5020, as plc.port)")
    plc.add_argument(
        "--command", dest="plc_command", help="PackML command to send: a name (Start, Stop, Reset, ...) or 1..9"
    )
    plc.add_argument("--recipe", type=int, help="recipe number written before the command")
    plc.add_argument(
        "--watch",
        type=float,
        default=0.0,
        help="seconds to keep beating and printing the state; after a command, the watch ends early once the "
        "cell has moved on and come to rest in Complete, Stopped or Aborted",
    )
    plc.add_argument(
        "--wait",
        type=float,
        default=30.0,
        metavar="S",
        help="seconds to wait for the daemon: its Modbus server to answer, then the command to be taken (default 30)",
    )
    plc.add_argument(
        "--pump-prime-s",
        type=float,
        default=0.0,
        help="the concrete pump reports ready (holding register 3 = 1) this many seconds after the start (default 0)",
    )
    plc.add_argument(
        "--no-pump", action="store_true", help="no pump: holding register 3 is left as it is (a spray step waits)"
    )
    plc.set_defaults(handler=run_plc)


def run_plc(args: argparse.Namespace) -> int:
    import time

    from cellctl.errors import ConfigError
    from drivers.plc import registers

    if not 0 <= args.watch < float("inf"):
        raise ConfigError(f"--watch must be a finite number of seconds >= 0, got {args.watch:g}")
    if not 0 <= args.wait <= 3600:
        raise ConfigError(f"--wait must be 0 to 3600 s, got {args.wait:g}")
    if not 0 <= args.pump_prime_s < float("inf"):
        raise ConfigError(f"--pump-prime-s must be a finite number of seconds >= 0, got {args.pump_prime_s:g}")
    if args.recipe is not None and not 0 <= args.recipe <= 0xFFFF:
        raise ConfigError(f"--recipe must fit a holding register (0..65535), got {args.recipe}")
    try:
        command = registers.command_number(args.plc_command) if args.plc_command is not None else None
    except ValueError as error:
        raise ConfigError(f"--command: {error}") from None
    with _connect(args) as plc:
        if command is not None:
            plc.command(command, args.recipe)
            plc.wait_taken(args.wait)
            print(f"cellctl sim plc: command {registers.COMMANDS[command]} taken", file=sys.stderr)
        deadline = time.monotonic() + args.watch
        last: tuple[object, bool] | None = None
        moved_on = False  # a state outside AT_REST seen since the command (the register may lag the take)
        while True:
            state = plc.read_state()
            moved_on = moved_on or state.state_name not in AT_REST
            if (state, plc.pump_ready) != last:
                print(
                    f"state {state.state_name} step {state.step} progress {state.progress}% alarm {state.alarm} "
                    f"heartbeat {state.heartbeat} last_command {state.last_command} results {list(state.results)} "
                    f"pump {'ready' if plc.pump_ready else 'not ready'}",
                    flush=True,
                )
                last = (state, plc.pump_ready)
            if time.monotonic() >= deadline or (command is not None and moved_on and state.state_name in AT_REST):
                return 0
            time.sleep(0.2)


AT_REST = ("Complete", "Stopped", "Aborted")  # where a recipe run ends; sim plc's watch ends there after a command


def _connect(args: argparse.Namespace) -> PlcTwin:
    """The PLC twin on the daemon's Modbus server, tried every 0.5 s for --wait s (a daemon just started
    opens its server after its set-up); pymodbus's line per refused attempt is kept quiet meanwhile."""
    import logging
    import time

    from cellctl.errors import PlcError
    from drivers.plc.twin import PlcTwin

    deadline = time.monotonic() + args.wait
    pymodbus = logging.getLogger("pymodbus")
    level = pymodbus.level
    pymodbus.setLevel(logging.CRITICAL)
    try:
        while True:
            try:
                return PlcTwin(args.host, args.port, pump_prime_s=None if args.no_pump else args.pump_prime_s)
            except PlcError as error:
                if time.monotonic() >= deadline:
                    raise PlcError(f"{error} within {args.wait:g} s (is `cellctl run` serving there?)") from None
                time.sleep(0.5)
    finally:
        pymodbus.setLevel(level)


SUBCOMMANDS = [_register_render, _register_robot, _register_camera, _register_plc]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser("sim", help="the simulated world: render captures, run the robot, camera, PLC twins")
    sub = parser.add_subparsers(dest="sim_command", required=True, metavar="SUBCOMMAND")
    for add in SUBCOMMANDS:
        add(sub)


def load_scene_argument(scene: str, background_m: float | None = None) -> Scene:
    """A Scene from a name or a YAML file path; --background overrides the backdrop distance."""
    from cellctl.errors import ConfigError
    from drivers.sim.scene_file import load_scene
    from drivers.sim.scenes import SCENES, scene_by_name

    overrides = {} if background_m is None else {"background_m": background_m}
    if scene in SCENES:
        return scene_by_name(scene, **overrides)
    path = Path(scene)
    if path.suffix in (".yaml", ".yml") or path.exists():
        loaded = load_scene(path)
        if background_m is not None:
            backdrops = loaded.of_kind("backdrop")
            if not backdrops:
                raise ConfigError(f"{path}: --background given but the scene has no backdrop")
            for backdrop in backdrops:
                backdrop.distance_m = background_m
        return loaded
    raise ConfigError(f"unknown scene {scene!r}; expected one of {', '.join(SCENES)} or a scene YAML file")


def run_render(args: argparse.Namespace) -> int:
    import numpy as np

    from cellctl.errors import ConfigError
    from cellctl.formats import CAPTURE_FILES, CAPTURE_REQUIRED, check_replaceable, write_capture
    from drivers.sim.optics import helios_camera_model
    from drivers.sim.render import render_capture, truth_path_for, write_truth

    if args.seed is not None and not 0 <= args.seed < 2**32:
        raise ConfigError(f"--seed must be an integer from 0 to {2**32 - 1}, got {args.seed}")
    if args.frames < 1:
        raise ConfigError(f"--frames must be at least 1, got {args.frames}")
    if args.distance is not None and not 0.05 <= args.distance <= 20:
        raise ConfigError(f"--distance must be between 0.05 and 20 m, got {args.distance:g}")
    if args.background is not None and not 0 < args.background <= 50:
        raise ConfigError(f"--background must be between 0 and 50 m, got {args.background:g}")
    if not -360 <= args.angle <= 360:
        raise ConfigError(f"--angle must be between -360 and 360 degrees, got {args.angle:g}")
    out = Path(args.out)
    if out.name in ("", ".."):
        raise ConfigError(f"--out {args.out}: name the capture folder to write (its name is the capture's name)")
    check_replaceable(
        out, CAPTURE_FILES, CAPTURE_REQUIRED
    )  # an earlier capture is replaced; anything else is the user's
    scene = load_scene_argument(args.scene, args.background)
    camera = helios_camera_model(distortion=args.distortion)
    camera_in_world = scene.camera_pose(args.distance, args.angle)
    capture, truth = render_capture(
        scene,
        camera,
        camera_in_world,
        out.name,
        frames=args.frames,
        rng=np.random.default_rng(args.seed),
        noise=not args.no_noise,
        systematic=not args.no_noise,
    )
    try:
        write_capture(out, capture)
        truth_path = write_truth(truth_path_for(out), truth)
        if args.preview:
            from cellctl.formats import write_png
            from drivers.sim.preview import side_by_side

            preview_path = out.with_name(out.name + ".preview.png")
            preview = write_png(preview_path, side_by_side(capture.depth_m, capture.intensity))
            print(f"cellctl sim render: preview {preview}", file=sys.stderr)
    except OSError as error:
        raise ConfigError(f"--out {args.out}: cannot write the capture ({error.strerror or error})") from None
    valid = float(np.isfinite(capture.depth_m).mean())
    points = len(truth.get("grid_points_m", []))
    print(
        f"cellctl sim render: wrote {out} ({valid:.0%} valid pixels) and its truth {truth_path}"
        + (f" ({points} grid points visible)" if "grid_points_m" in truth else ""),
        file=sys.stderr,
    )
    return 0
