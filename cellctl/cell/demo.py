"""The whole cycle on the simulated cell, through the real drivers over loopback.

The robot twin (TCP), a Helios twin per camera (GigE Vision) and the daemon's Modbus server run in
this process (the camera twins in child processes); a PLC client sends Reset and Start over Modbus
and follows the state, step and progress registers until Complete. The cell starts uncalibrated:
first the calibrate recipe (3) with the A1 checkerboard on the stand (hand-eye calibration and the
lens's optics, which become the cell's), then the mesh is hung and scan-and-plan (1) and spray (2)
run, then the as-built scan (6) of what was sprayed and the touch-up (7) of what it shows too thin.
Only then are the sessions' results compared with the scene's truth (the true mount, the true
crossings, the layer the simulator deposited) and DIR/summary.json is written: truth scores, it never
feeds the cell.

Figures: compute_s is the method's time (extraction, fusion, surfaces, view and spray planning:
session.json timings compute.*); cycle_s is the time the cell would need: the robot's motion
time as its (simulated) controller accounts it, the cameras' acquisition time at 30 frames/s, and
compute_s. The twins render frames on a CPU far slower than a camera, so the wall time is longer.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cellctl.errors import CellctlError

if TYPE_CHECKING:
    from cellctl.kinematics import KinematicError

log = logging.getLogger(__name__)

# The demo's mesh: double-curved, 2.0 x 1.25 m of crossings (2.5 m²), 80 mm pitch, 4 mm bars.
DEMO_SCENE = {
    "scene": "mesh_curved",
    "size_m": [2.0, 1.25],
    "curvature_1_m": [0.35, 0.25],
    "pitch_m": 0.08,
    "bar_diameter_m": 0.004,
    "background_m": 2.0,
}
# The coarse scan's 4 x 4 poses around the configured work area (config mesh.work_area_in_base):
# spread wide enough that the outer views reach the edges of a 2.5 m² mesh.
COARSE_SCAN: dict[str, Any] = {"distance_m": 1.1, "spread_m": (1.8, 1.0), "converge": 0.3}


def _say(message: str) -> None:
    print(f"cellctl demo: {message}", file=sys.stderr, flush=True)


def scene_spec(out: Path) -> str:
    """The demo scene as a scene file (the camera twin renders "scene:FILE.yaml")."""
    import yaml

    from cellctl.formats import atomic_write_bytes

    path = out / "scene.yaml"
    atomic_write_bytes(path, yaml.safe_dump(DEMO_SCENE, sort_keys=False).encode())
    return str(path)


def compare_with_truth(points_m: np.ndarray, truth_m: np.ndarray, pitch_m: float) -> dict[str, Any]:
    """Fused grid points against the true crossings: found (a fused point within a quarter pitch),
    3D RMSE of those pairs, and false points (fused points near no crossing)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points_m, float).reshape(-1, 3)
    truth = np.asarray(truth_m, float).reshape(-1, 3)
    if not len(points):
        return {"found": 0, "rmse_mm": float("nan"), "false_points": 0, "max_error_mm": float("nan")}
    distance, nearest = cKDTree(points).query(truth)
    matched = distance < pitch_m / 4
    false = cKDTree(truth).query(points)[0] >= pitch_m / 4
    errors = distance[matched]
    return {
        "found": int(matched.sum()),
        "rmse_mm": float(np.sqrt(np.mean(errors**2)) * 1000) if len(errors) else float("nan"),
        "max_error_mm": float(errors.max() * 1000) if len(errors) else float("nan"),
        "false_points": int(false.sum()),
    }


@dataclass
class RunningCell:
    """The simulated cell with its daemon serving and a PLC client connected (see running_cell)."""

    out: Path
    config: Any
    scene: Any
    cell: Any
    plc: Any
    daemon: Any
    client: Any

    def start_recipe(self, recipe: int = 1) -> None:
        """Reset, select the recipe, report the (simulated) pump ready and Start, as the PLC does."""
        from cellctl.cell.packml import Command, State
        from drivers.plc import registers

        self.client.command(Command.RESET)
        self.client.wait_state(State.IDLE, 60)
        self.client.select_recipe(recipe)
        self.client.write(registers.PUMP_READY, 1)
        self.client.command(Command.START)

    def run_recipe(self, recipe: int, timeout_s: float) -> tuple[Path, dict[str, Any]]:
        """Start a recipe, follow it to its end: (session folder, session.json); CellctlError unless Complete."""
        from cellctl.cell.packml import State
        from cellctl.cell.session import read_session

        before = len(self.daemon.store.sessions())
        _say(f"PLC: Reset, recipe {recipe}, Start (over {self.plc.describe()})")
        self.start_recipe(recipe)
        final = _follow(self.client, self.daemon, timeout_s)
        sessions = self.daemon.store.sessions()
        folder = sessions[-1] if len(sessions) > before else None  # none when the recipe could not start
        record = read_session(folder) if folder is not None else {}
        if final != State.COMPLETE or folder is None:
            alarm = self.daemon.alarm_message or record.get("reason", "")
            raise CellctlError(
                f"recipe {recipe} ended in {final.label}: alarm {self.daemon.alarm}: {alarm} "
                f"(session {folder or 'none'})"
            )
        return folder, record


@contextmanager
def running_cell(
    out: Path,
    frames_averaged: int = 4,
    overrides: tuple[str, ...] = (),
    camera_address: str = "127.0.0.1",
    scene: str | None = None,
    calibration: Path | None = None,
) -> Iterator[RunningCell]:
    """Twins, daemon (in a thread) and PLC client for the demo scene (or the drivers.sim scene
    named, placed where the mesh would be); everything stops on exit. The cell starts uncalibrated,
    as a real one; calibration: a folder of CAM.json files a calibrate recipe wrote (tests of single
    recipes take tests/data/sim_cell_calibration), copied into the cell's store unless it holds a
    calibration already."""
    from cellctl.cell.plc_client import PlcClient
    from cellctl.cell.service import build_daemon
    from cellctl.cell.simcell import SimScene, SimulatedCell
    from cellctl.config import load_config
    from cellctl.formats import write_pose_set
    from cellctl.planning.views import make_coarse_pose_set
    from drivers.plc.server import ModbusPlcServer

    out = Path(out).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CellctlError(f"{out}: cannot use as the output folder ({error.strerror or error})") from None
    base = [
        f"sessions.dir={out / 'sessions'}",
        f"scan.coarse_poses={out / 'poses' / 'coarse.yaml'}",
        f"cameras.0.frames_averaged={frames_averaged}",
        "sim.time_scale=0.0",
        "rerun.serve=false",
        *overrides,
    ]
    # the coarse pose set is written first: a config names only files that exist (load_config reads them)
    nominal = load_config(None, [item for item in base if not item.startswith("scan.coarse_poses=")])
    write_pose_set(
        out / "poses" / "coarse.yaml",
        make_coarse_pose_set(
            nominal.cameras[0].nominal_camera_in_tcp.matrix, nominal.mesh.work_area_in_base.pos_m, **COARSE_SCAN
        ),
        "cellctl demo: the 16 coarse scan poses (flange, tool0) around the configured work area",
    )
    config = load_config(None, base)
    sim_scene = SimScene(scene or scene_spec(out))
    cell = SimulatedCell(config, sim_scene, camera_address=camera_address)
    plc = daemon = thread = client = None
    try:
        config = load_config(None, base + cell.start())
        plc = ModbusPlcServer("tcp", host="127.0.0.1", port=0)
        daemon = build_daemon(config, plc, connect=lambda: cell.connect_devices(config))
        if calibration is not None and not any(daemon.store.calibration_dir.glob("*.json")):
            install_calibration(Path(calibration), daemon.store.calibration_dir)
        daemon.start_up()
        thread = threading.Thread(target=daemon.serve, name="daemon", daemon=True)
        thread.start()
        assert plc.address is not None  # a TCP server has its bound address once constructed
        client = PlcClient(*plc.address)
        client.keep_heartbeat(0.3)
        yield RunningCell(out, config, sim_scene, cell, plc, daemon, client)
    finally:
        if client is not None:
            client.close()
        if daemon is not None:
            daemon.request_stop()
        if thread is not None:
            thread.join(30)
        if plc is not None:
            plc.close()
        cell.close()


def install_calibration(source: Path, store_dir: Path) -> None:
    """Copy the CAM.json files of a calibrate recipe's output (a store's or a session's calibration/
    folder) into a cell's calibration folder, atomically each."""
    from cellctl.formats import atomic_write_bytes

    files = sorted(source.glob("*.json"))
    if not files:
        raise CellctlError(f"{source}: no calibration (CAM.json) in it")
    for path in files:
        atomic_write_bytes(store_dir / path.name, path.read_bytes())


def run_demo(
    out: Path, recipe: int = 1, timeout_s: float = 1200.0, frames_averaged: int = 4, seed: int | None = None
) -> dict[str, Any]:
    """Calibrate (recipe 3) an uncalibrated cell, then the recipe asked for (1: scan and plan, then
    spray, recipe 2, the path it planned); DIR/summary.json scores the sessions against the truth.
    seed: the simulated cell's sim.seed (its arm's kinematic error, the robot's and the cameras' noise)."""
    from cellctl.formats import write_json

    started = time.perf_counter()
    out = Path(out).resolve()
    _say("uncalibrated cell: the A1 checkerboard on the stand; starting the twins and the daemon")
    overrides = () if seed is None else (f"sim.seed={seed}",)
    with running_cell(out, frames_averaged, overrides, scene="checkerboard") as running:
        calibration_folder, _ = running.run_recipe(3, timeout_s)
        calibration = _calibration_error(running)
    _say("the mesh on the stand; starting the twins and the daemon again")
    with running_cell(out, frames_averaged, overrides) as running:
        folder, record = running.run_recipe(recipe, timeout_s)
        arm = running.cell.robot_twin.controller.kinematic_error  # the arm twin's truth: scoring only
        sim_seed = int(running.config.sim.seed)
        spray_record: dict[str, Any] = {}
        spray_folder = folder
        asbuilt: dict[str, Any] = {}
        if recipe == 1:  # then spray the path it planned (recipe 5, full-cycle, sprays within its session)
            spray_folder, spray_record = running.run_recipe(2, timeout_s)
            asbuilt = _asbuilt_and_touch_up(running, timeout_s)
        elif "layer_within_20pct" in record["results"]:
            spray_record = record
        scene = running.scene
    summary = score(folder, record, scene, started, arm)
    summary.update(calibration)
    summary["calibration_session"] = str(calibration_folder)
    summary["sim_seed"] = sim_seed
    if spray_record:
        sprayed = spray_record["results"]
        for key in SPRAY_KEYS:
            summary[key] = float(sprayed.get(key, float("nan")))
        summary["spray_session"] = str(spray_folder)
    summary.update(asbuilt)
    summary["not_measured"] = [key for key in ASBUILT_KEYS if key not in summary]
    summary["wall_s"] = time.perf_counter() - started
    write_json(out / "summary.json", summary)
    return summary


SPRAY_KEYS = ("executed_standoff_error_mm", "executed_speed_error_pct", "layer_within_20pct")
# DESIGN's demo summary keys of the as-built scan and the touch-up (recipes 6 and 7 after spraying)
ASBUILT_KEYS = ("asbuilt_rmse_mm", "under_sprayed_pct")


def _asbuilt_and_touch_up(running: RunningCell, timeout_s: float) -> dict[str, Any]:
    """The as-built scan (recipe 6) scored against the layer the simulator deposited, then the
    touch-up (recipe 7) and the area under 80 % of the target layer the simulator has after it."""
    from cellctl.cell.asbuilt_step import read_thickness_map

    started = time.perf_counter()
    target = running.config.spray.layer_thickness_m
    scan_folder, scan_record = running.run_recipe(6, timeout_s)
    measured = read_thickness_map(scan_folder / "asbuilt_thickness.json")
    truth = running.cell.layer_thickness_m(measured.points)  # scoring only, once the recipe is done
    scored = measured.measured & np.isfinite(truth)
    error = (measured.thickness_m - truth)[scored]
    weights = measured.areas[scored]
    under_before = running.cell.layer_truth().under_pct(target)
    touch_folder, touch_record = running.run_recipe(7, timeout_s)
    results = touch_record["results"]
    after = running.cell.layer_truth()  # the layer both sprays left, over the mesh's area
    over = float(after.areas_m2[after.thickness_m > 1.2 * target].sum() / after.areas_m2.sum())
    return {
        "asbuilt_rmse_mm": float(np.sqrt(np.average(error**2, weights=weights)) * 1000) if len(error) else float("nan"),
        "asbuilt_max_error_mm": float(np.abs(error).max() * 1000) if len(error) else float("nan"),
        "asbuilt_bias_mm": float(np.average(error, weights=weights) * 1000) if len(error) else float("nan"),
        "asbuilt_scored_share": float(weights.sum() / measured.areas.sum()),
        "asbuilt_registration_rms_mm": float(scan_record["results"].get("asbuilt_registration_rms_mm", float("nan"))),
        "asbuilt_measured_under_80pct": float(scan_record["results"].get("asbuilt_under_80pct", float("nan"))),
        "under_sprayed_before_touch_up_pct": float(under_before),
        "under_sprayed_pct": float(after.under_pct(target)),
        "layer_within_20pct_after_touch_up": float(after.within_pct(target) / 100),
        "over_sprayed_after_touch_up": over,
        "touch_up_spraying_poses": int(results.get("touch_up_spraying_poses", 0)),
        "touch_up_nozzle_on_s": float(results.get("touch_up_nozzle_on_s", 0.0)),
        "asbuilt_session": str(scan_folder),
        "touch_up_session": str(touch_folder),
        "asbuilt_wall_s": time.perf_counter() - started,
    }


def _calibration_error(running: RunningCell) -> dict[str, float]:
    """The cell's own calibration (what recipe 3 left in the store) against the twin's true mount:
    the largest translation (mm) and rotation (mrad) error over the cameras; and (controller_frame)
    against the mount the controller's flange frame carries: the true one moved by the arm twin's
    flange length and joint-6 offset (KinematicError.frame_parts), which no hand-eye data separate
    from it and which the cell, georeferencing with the controller's poses, needs in it."""
    from cellctl.cell.simcell import true_camera_in_tcp
    from cellctl.formats import read_camera_in_tcp
    from cellctl.geometry import transform_difference

    _, flange, _ = running.cell.robot_twin.controller.kinematic_error.frame_parts()  # truth: scoring only
    figures: dict[str, float] = {}
    for suffix, frame in (("", np.eye(4)), ("_controller_frame", flange)):
        errors = [
            transform_difference(
                read_camera_in_tcp(running.daemon.store.calibration_dir / f"{camera.name}.json"),
                frame @ true_camera_in_tcp(camera),
            )
            for camera in running.config.cameras
        ]
        figures[f"calibration_error{suffix}_mm"] = max(t for t, _ in errors) * 1000
        figures[f"calibration_error{suffix}_mrad"] = max(r for _, r in errors) * 1000
    return figures


def score(
    folder: Path, record: dict[str, Any], scene: Any, started: float, arm: KinematicError | None = None
) -> dict[str, Any]:
    """The scan-and-plan session's figures, the fused grid points against the scene's truth; with the
    arm twin's kinematics.KinematicError (arm) also against the truth in the controller's base frame
    (rmse_controller_frame_mm): the world's moved by the arm's shoulder height and joint-1 offset
    (KinematicError.frame_parts), a change of base frame no data of the cell can see and every
    coordinate the cell uses (its poses, the spray path) is in."""
    from cellctl.formats import read_json
    from cellctl.geometry import apply_transform, invert_transform

    truth = scene.truth()
    results = record["results"]
    timings = record["timings"]
    fused = read_json(folder / "grid_points_refined.json", "fused grid points")
    comparison = compare_with_truth(np.asarray(fused["grid_points_m"]), truth["grid_points_m"], truth["pitch_m"])
    frames: dict[str, float] = {}
    if arm is not None:
        base, _, _ = arm.frame_parts()
        in_controller = apply_transform(invert_transform(base), truth["grid_points_m"])
        controller = compare_with_truth(np.asarray(fused["grid_points_m"]), in_controller, truth["pitch_m"])
        frames = {
            "rmse_controller_frame_mm": controller["rmse_mm"],
            "max_error_controller_frame_mm": controller["max_error_mm"],
        }
    compute_s = float(sum(v for k, v in timings.items() if k.startswith("compute.")))
    motion_s = float(timings.get("robot.motion_s", 0.0))
    camera_s = float(timings.get("acquire.camera_s", 0.0))
    return {
        "grid_points_found": comparison["found"],
        "grid_points_truth": len(truth["grid_points_m"]),
        "grid_points_fused": int(results.get("grid_points", 0)),
        "false_points": comparison["false_points"],
        "rmse_mm": comparison["rmse_mm"],
        "max_error_mm": comparison["max_error_mm"],
        **frames,
        "area_m2": float(results.get("area_m2", float("nan"))),
        "area_truth_m2": float(truth["area_m2"]),
        "volume_m3": float(results.get("volume_m3", float("nan"))),
        "spray_poses": int(results.get("spray_poses", 0)),
        "min_clearance_m": float(results.get("min_clearance_m", float("nan"))),
        "compute_s": compute_s,
        "cycle_s": motion_s + camera_s + compute_s,
        "robot_motion_s": motion_s,
        "camera_acquisition_s": camera_s,
        "coarse_views": int(results.get("coarse_poses", 0)),
        "refined_views": int(results.get("refined_views", 0)),
        "wall_s": time.perf_counter() - started,
        "compute_breakdown_s": {k: v for k, v in timings.items() if k.startswith("compute.")},
        "scene": str(scene.spec),
        "session": str(folder),
        "recording": str(folder / "recording.rrd"),
    }


def _follow(client: Any, daemon: Any, timeout_s: float) -> Any:
    """Print state, step and progress as they change until a wait state (Complete, Aborted, ...)."""
    from cellctl.cell.packml import State
    from drivers.plc import registers

    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        values = client.inputs(registers.PROGRESS + 1)
        state, step, progress = State(values[registers.STATE]), values[registers.STEP], values[registers.PROGRESS]
        view = (state, step, progress // 5)
        if view != last:
            last = view
            name = ""
            if daemon.worker is not None and 1 <= step <= len(daemon.worker.recipe.steps):
                name = f" {daemon.worker.recipe.steps[step - 1].name}"
            _say(f"{state.label:<10} step {step}{name} {progress:3d}%")
        if state in (State.COMPLETE, State.ABORTED, State.STOPPED):
            return state
        time.sleep(0.1)
    raise CellctlError(f"the cycle did not finish within {timeout_s:.0f} s")


def print_summary(summary: dict[str, Any]) -> None:
    lines = [
        f"grid points   {summary['grid_points_found']} of {summary['grid_points_truth']} found, "
        f"RMSE {summary['rmse_mm']:.2f} mm (max {summary['max_error_mm']:.2f} mm), "
        f"{summary['false_points']} false"
        + (
            f"; in the controller's base frame RMSE {summary['rmse_controller_frame_mm']:.2f} mm "
            f"(max {summary['max_error_controller_frame_mm']:.2f} mm)"
            if "rmse_controller_frame_mm" in summary
            else ""
        ),
        f"area          {summary['area_m2']:.3f} m² (truth {summary['area_truth_m2']:.3f} m²)",
        f"concrete      {summary['volume_m3'] * 1000:.1f} l",
        f"spray path    {summary['spray_poses']} poses, min clearance {summary['min_clearance_m'] * 1000:.0f} mm",
        f"compute       {summary['compute_s']:.1f} s",
        f"cycle         {summary['cycle_s']:.0f} s simulated ({summary['robot_motion_s']:.0f} s robot motion, "
        f"{summary['coarse_views']} coarse + {summary['refined_views']} refined views)",
        f"session       {summary['session']}",
    ]
    if "calibration_error_mm" in summary:
        lines.insert(
            0,
            f"calibration   {summary['calibration_error_mm']:.2f} mm, {summary['calibration_error_mrad']:.2f} mrad "
            "off the true mount (the cell's own, recipe 3)"
            + (
                f"; {summary['calibration_error_controller_frame_mm']:.2f} mm, "
                f"{summary['calibration_error_controller_frame_mrad']:.2f} mrad in the controller's flange frame"
                if "calibration_error_controller_frame_mm" in summary
                else ""
            ),
        )
    if "layer_within_20pct" in summary:
        lines.insert(
            -1,
            f"spraying      standoff within {summary['executed_standoff_error_mm']:.1f} mm, speed within "
            f"{summary['executed_speed_error_pct']:.1f} %, layer within +-20 % on "
            f"{summary['layer_within_20pct'] * 100:.1f} % of the area",
        )
    if "asbuilt_rmse_mm" in summary:
        lines.insert(
            -1,
            f"as-built      thickness RMSE {summary['asbuilt_rmse_mm']:.2f} mm against the simulator's layer on "
            f"{summary['asbuilt_scored_share'] * 100:.1f} % of the area; under 80 %: "
            f"{summary['under_sprayed_before_touch_up_pct']:.2f} % -> {summary['under_sprayed_pct']:.2f} % after the "
            f"touch-up ({summary['touch_up_spraying_poses']} spraying poses)",
        )
    if summary.get("not_measured"):
        lines.append(f"not measured  {', '.join(summary['not_measured'])}")
    for line in lines:
        _say(line)
