"""A camera fixed in the cell (eye_to_hand) in the sphere validation and the as-built scan, through the
real drivers on the simulated cell (one fixed camera, its nominal camera_in_base as the session's
calibration, single captures: lean):

- sphere validation: it captures once where it stands (no poses), the spheres fitted in the base frame
  through its camera_in_base (the fitted centres are where that calibration puts the true ones), and
  `cellctl validate spheres` finds the same on the session; the spheres out of its view are refused in
  one line naming the camera;
- as-built: it captures once where it stands (no views planned), its cloud through its CameraMount (the
  cloud, with the nominal's known error taken off for scoring, lies on the true mesh); its bare capture
  is the registration's reference, and the bare captures that reference cannot use are named in a log line.

The camera twin runs in a user + network namespace of its own (drivers/camera/netns.py)."""

from __future__ import annotations

import json
import logging
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from eye_to_hand_helpers import fixed_camera_config

REPO = Path(__file__).resolve().parents[1]
ADDRESS = "127.0.0.2"  # the twin, in the test's own network namespace

pytestmark = pytest.mark.slow


def scenario(tmp_path: Path) -> dict[str, Any]:
    """The sphere validation on the sphere scene, then a coarse scan, its surface as the bare one and the
    as-built scan on the mesh scene; the figures the test checks (run in a namespace with 127.0.0.2)."""
    from cellctl.cell import steps
    from cellctl.cell.asbuilt_step import asbuilt_scan
    from cellctl.cell.devices import prepare_session
    from cellctl.cell.params import AsBuiltParams, ScanParams, SphereParams, SurfaceParams
    from cellctl.cell.recipe import load_recipes
    from cellctl.cell.runner import Gate, StepContext
    from cellctl.cell.session import SessionStore
    from cellctl.cell.simcell import SimScene, SimulatedCell, true_camera_in_base
    from cellctl.cli import main
    from cellctl.config import PoseConfig, load_config
    from cellctl.formats import write_json
    from cellctl.geometry import apply_transform, invert_transform
    from cellctl.reconstruction.georeference import read_camera_mount

    messages: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: messages.append(record.getMessage())  # type: ignore[method-assign]
    logging.getLogger("cellctl").addHandler(handler)
    config_path = fixed_camera_config(tmp_path, coarse_picks=(5,))  # one coarse pose
    config = load_config(config_path)
    camera = config.camera("post")
    nominal = camera.nominal_camera_in_base.matrix
    # the cell's calibration of the post: its nominal place, written as the calibrate recipe writes one
    write_json(
        SessionStore(Path(config.sessions.dir)).calibration_dir / "post.json",
        {"mount": "eye_to_hand", "camera_in_base": nominal},
    )
    # scoring only: where the nominal calibration puts a true base-frame point
    seen = nominal @ invert_transform(true_camera_in_base(camera))

    def context(cell: SimulatedCell) -> tuple[StepContext, Any]:
        devices = cell.connect_devices(load_config(config_path, cell.start()))
        store = SessionStore(Path(config.sessions.dir))
        session = store.create(load_recipes()[1], config)
        ctx = StepContext(config, Gate(), devices.robot, session, cameras=devices.cameras, store=store)
        ctx.data.update(prepare_session(config, store)(session, devices))
        return ctx, devices

    figures: dict[str, Any] = {}
    scene = SimScene("spheres")
    cell = SimulatedCell(config, scene, camera_address=ADDRESS)
    try:
        ctx, devices = context(cell)
        steps.sphere_validation(ctx, SphereParams(frames_averaged=4))
        behind = PoseConfig((-1.0, -0.8, 1.4), (0.5, -0.5, 0.5, -0.5))  # behind the post, on the robot's far side
        try:
            steps.sphere_validation(ctx, SphereParams(center_in_base=behind))
            figures["refusal"] = None
        except steps.MethodError as error:
            figures["refusal"] = str(error)
        devices.close()
    finally:
        cell.close()
    report = json.loads((ctx.session.folder / "sphere_validation.json").read_text())
    # the same session offline: cellctl validate spheres reads the post's mount from the session's calibration
    offline = tmp_path / "offline.json"
    code = main(["validate", "spheres", str(ctx.session.folder), "--step", "spheres", "--json", str(offline)])
    figures["offline"] = {"code": code, **(json.loads(offline.read_text()) if code == 0 else {})}
    true_centres = apply_transform(scene.scene_in_base, np.array([s.center for s in scene.load().of_kind("sphere")]))
    fitted = np.array([sphere["center_m"] for sphere in report["spheres"]])
    nearest = [int(np.argmin(np.linalg.norm(true_centres - c, axis=1))) for c in fitted]
    figures["spheres"] = {
        "camera": report["camera"],
        "mount": report["mount"],
        "captures": report["captures"],
        "folders": len(list((ctx.session.folder / "captures" / "spheres").iterdir())),
        "rmse_mm": report["rmse_mm"],
        "matched": sorted(nearest),
        "centres_m": fitted.tolist(),
        # the fitted centres against where the session's calibration puts the true ones, and the true ones
        "centre_error_mm": [
            float(np.linalg.norm(c - apply_transform(seen, true_centres[k][None])[0])) * 1000
            for c, k in zip(fitted, nearest, strict=True)
        ],
        "offset_from_truth_mm": [
            float(np.linalg.norm(c - true_centres[k])) * 1000 for c, k in zip(fitted, nearest, strict=True)
        ],
    }

    scene = SimScene()
    cell = SimulatedCell(config, scene, camera_address=ADDRESS)
    try:
        ctx, devices = context(cell)
        steps.coarse_scan(ctx, ScanParams(frames_averaged=1))
        steps.coarse_surface(ctx, SurfaceParams())
        ctx.data["fine_surface"] = ctx.data["coarse_surface"]  # the bare surface as this camera saw it
        folder = ctx.session.folder
        refined = folder / "captures" / "refined"
        (refined / "000").mkdir(parents=True)  # a capture folder without its pose.json
        shutil.copytree(folder / "captures" / "coarse" / "000", refined / "001")
        pose = json.loads((refined / "001" / "pose.json").read_text())
        (refined / "001" / "pose.json").write_text(json.dumps({**pose, "camera": "cam9"}))  # not this cell's
        shutil.copytree(folder / "captures" / "coarse" / "000", refined / "002")  # the post's bare capture
        messages.clear()
        asbuilt_scan(ctx, AsBuiltParams(frames_averaged=1))
        devices.close()
        truth = scene.truth()["grid_points_m"]
    finally:
        cell.close()
    asbuilt = sorted((folder / "captures" / "asbuilt").iterdir())
    results = json.loads((folder / "session.json").read_text())["results"]
    cloud = _read_ply(folder / "asbuilt_cloud.ply")
    mount = read_camera_mount(folder / "calibration" / "post.json")
    figures["asbuilt"] = {
        "captures": [json.loads((p / "pose.json").read_text())["camera"] for p in asbuilt],
        "views": results["asbuilt_views"],
        "result_captures": results["asbuilt_captures"],
        "mount": mount.mount,
        "mount_is_nominal": bool(np.allclose(mount.matrix, nominal)),
        "registration_points": results["asbuilt_registration_points"],
        "registration_mm": results["asbuilt_registration_mm"],
        "reference_log": [m for m in messages if "registration's reference" in m],
        # scoring: the cloud with the nominal's known error taken off, against the true crossings' surface
        "on_truth": _on_surface(apply_transform(invert_transform(seen), cloud), truth),
        "as_written": _on_surface(cloud, truth),
    }
    return figures


def _read_ply(path: Path) -> np.ndarray:
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    return np.frombuffer(data[end:], "<f4").reshape(-1, 3).astype(float)


def _on_surface(cloud: np.ndarray, crossings: np.ndarray) -> dict[str, float]:
    """Distances of the cloud's points to the plane through their 6 nearest true crossings, for the
    points within 0.1 m of a crossing: how many lie within 10 mm of that surface, and their median |d|."""
    from scipy.spatial import cKDTree

    distance, index = cKDTree(crossings).query(cloud, k=6)
    near = distance[:, 0] < 0.1
    neighbours = crossings[index[near]]
    centred = neighbours - neighbours.mean(axis=1, keepdims=True)
    normals = np.linalg.svd(centred)[2][:, -1]
    d = np.abs(np.sum((cloud[near] - neighbours.mean(axis=1)) * normals, axis=1))
    close = d < 0.01
    return {"near": int(near.sum()), "close": int(close.sum()), "median_mm": float(np.median(d[close]) * 1000)}


def test_a_fixed_camera_validates_on_spheres_and_scans_the_as_built_layer_where_it_stands(tmp_path):
    from drivers.camera.netns import namespaces_available, run_in_namespace

    if not namespaces_available():
        pytest.skip("no user + network namespaces (unshare -rn)")
    out = tmp_path / "figures.json"
    done = run_in_namespace([sys.executable, __file__, str(tmp_path), str(out)], [ADDRESS], REPO)
    assert done.returncode == 0, done.stderr[-3000:]
    figures = json.loads(out.read_text())
    print(json.dumps(figures, indent=1))
    spheres = figures["spheres"]
    assert (spheres["camera"], spheres["mount"], spheres["captures"], spheres["folders"]) == (
        "post",
        "eye_to_hand",
        1,
        1,
    )  # one capture where it stands, no poses
    assert spheres["matched"] == [0, 1, 2]  # each true sphere found once
    assert spheres["rmse_mm"] < 5.0, spheres
    assert max(spheres["centre_error_mm"]) < 4.0, spheres  # where the session's camera_in_base puts them
    assert min(spheres["offset_from_truth_mm"]) > 8.0, spheres  # ... which is the nominal's, not the truth
    offline = figures["offline"]
    assert offline["code"] == 0 and offline["captures"] == 1 and len(offline["spheres"]) == 3, offline
    for sphere in offline["spheres"]:  # its sphere centres are the step's (it also drops depth-edge pixels)
        gaps = np.linalg.norm(np.subtract(spheres["centres_m"], sphere["center_m"]), axis=1)
        assert gaps.min() < 0.002, (spheres["centres_m"], sphere)
    refusal = figures["refusal"]
    assert refusal is not None and "camera post" in refusal and "behind" in refusal and "\n" not in refusal
    asbuilt = figures["asbuilt"]
    assert asbuilt["captures"] == ["post"] and asbuilt["views"] == 0 and asbuilt["result_captures"] == 1
    assert asbuilt["mount"] == "eye_to_hand" and asbuilt["mount_is_nominal"]
    assert len(asbuilt["reference_log"]) == 1, asbuilt["reference_log"]
    line = asbuilt["reference_log"][0]
    assert line.endswith("reference: 000 (no pose.json), 001 (camera cam9: this session has no calibration of it)")
    # the post's bare capture (002) is the reference, georeferenced where it stands: the same view, no offset
    assert asbuilt["registration_points"] > 1000 and asbuilt["registration_mm"] < 1.0, asbuilt
    # on the true mesh (single frames at 1.1 m: ToF noise, and mixed pixels between the bars and the wall)
    on_truth, as_written = asbuilt["on_truth"], asbuilt["as_written"]
    assert on_truth["close"] > 0.5 * on_truth["near"] and on_truth["median_mm"] < 4.5, on_truth
    assert as_written["close"] < 0.7 * on_truth["close"], as_written  # the nominal's 21 mm show


if __name__ == "__main__":  # the scenario, inside the namespace the test made
    logging.basicConfig(level=logging.WARNING)
    result = scenario(Path(sys.argv[1]))
    Path(sys.argv[2]).write_text(json.dumps(result))
