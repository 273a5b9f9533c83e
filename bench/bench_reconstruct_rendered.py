"""Reconstruction end to end on rendered sessions: ToF depth images -> robust extraction -> fusion -> surface.

A refined-style scan as the paper plans it (0.4 m standoff, 30 % overlap, 640 x 480, 10 frames per
view) of a planar and a double-curved 1.6 x 1.2 m mesh; prints found / false crossings, RMSE against
the simulator's truth and the area error. About 15 s a mesh on one core.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from cellctl.reconstruction import reconstruct_session
from drivers.sim.optics import helios_camera_model
from drivers.sim.scenes import scene_by_name
from simdata.scan_session import MESH_IN_BASE, mesh_normals, scan_views, write_scan_session

MATCH_M = 0.02  # a fused point further than this from every true crossing is a false point


def main() -> None:
    camera = helios_camera_model()
    for name in ("mesh_planar", "mesh_curved"):
        scene = scene_by_name(name, mesh_in_world=MESH_IN_BASE, size_m=(1.6, 1.2))
        mesh = scene.mesh
        if mesh is None:
            raise SystemExit(f"scene {name!r} has no rebar mesh")
        views = scan_views(mesh.grid_points_world(), mesh_normals(mesh), camera, standoff_m=0.4, overlap=0.3)
        with tempfile.TemporaryDirectory() as root:
            started = time.perf_counter()
            rng = np.random.default_rng(1)
            session = write_scan_session(Path(root) / "s", scene, mesh, views, camera, rng, frames=10)
            rendered_s = time.perf_counter() - started
            result = reconstruct_session(session, pitch_m=mesh.pitch_m)
            method_s = time.perf_counter() - started - rendered_s
        truth = np.asarray(mesh.grid_points_world())
        fused = np.asarray(result.grid_points_m).reshape(-1, 3)
        distance, _ = cKDTree(truth).query(fused)
        matched = distance < MATCH_M
        rmse_mm = 1000 * float(np.sqrt(np.mean(distance[matched] ** 2)))
        area_error = 100 * (result.area_m2 / mesh.area_m2() - 1)
        found = f"{int(matched.sum())}/{len(truth)} crossings, {int((~matched).sum())} false"
        accuracy = f"RMSE {rmse_mm:.2f} mm (max {1000 * distance[matched].max():.2f}), area {area_error:+.2f} %"
        timing = f"render {rendered_s:.0f} s, extraction + reconstruction {method_s:.1f} s"
        print(f"   {name}: {len(views)} views of {mesh.area_m2():.2f} m^2 -> {found}, {accuracy}; {timing}")
