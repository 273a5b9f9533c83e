"""Reconstruction compute for a 2.5 m^2 mesh seen in ~60 views: grid points -> fused -> surface -> volume.

Budget (DESIGN.md): fusion + surface + area for 2.5 m^2, ~60 views <= 2 s. The detections are
simulated (simdata.scan_session.simulate_detections) like the refined scan: 0.45 m standoff,
~50 % overlap, 3 mm/m noise, 2 false points per view, one view with a wrong pose.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial import cKDTree

from bench.timing import best_of
from cellctl.formats import Surface
from cellctl.reconstruction import FusedGrid, build_surface, fuse_detections, material_volume_m3
from drivers.sim.optics import helios_camera_model
from drivers.sim.scenes import RebarMesh
from simdata.scan_session import (
    MESH_IN_BASE,
    SimulatedDetections,
    distance_to_front_surface,
    mesh_normals,
    pose_error,
    sample_surface,
    scan_views,
    simulate_detections,
)


def main() -> None:
    camera = helios_camera_model()
    for label, curvature in (("planar", (0.0, 0.0)), ("double-curved", (0.5, 0.3))):
        mesh = RebarMesh(pitch_m=0.08, size_m=(1.84, 1.36), mesh_in_world=MESH_IN_BASE, curvature_1_m=curvature)
        truth, normals = mesh.grid_points_world(), mesh_normals(mesh)
        poses = scan_views(truth, normals, camera, standoff_m=0.45, overlap=0.42)
        rng = np.random.default_rng(0)
        wrong = {len(poses) // 3: pose_error((0.0, 0.03, 0.0), (0.0, 0.0, 0.01))}
        detections = simulate_detections(truth, normals, poses, camera, rng, false_per_view=2.0, wrong_views=wrong)
        n_detections = sum(len(v) for v in detections.views)

        def grid_pipeline(detections: SimulatedDetections = detections) -> tuple[FusedGrid, Surface, float]:
            fused = fuse_detections(detections.views, 0.005, 0.08, view_origins_m=detections.origins_m)
            surface = build_surface(fused, "grid")
            return fused, surface, material_volume_m3(surface, 0.03, 0.004, 0.08)

        seconds, (fused, surface, volume) = best_of(3, grid_pipeline)
        poisson_s, poisson = best_of(1, functools.partial(build_surface, fused, "poisson"))
        distance, _ = cKDTree(truth).query(fused.points_m)
        print(
            f"{label}: {mesh.area_m2():.2f} m2, {len(poses)} views, {n_detections} detections -> "
            f"{len(fused)}/{len(truth)} crossings, RMSE {1000 * np.sqrt(np.mean(distance**2)):.2f} mm, "
            f"max {1000 * distance.max():.1f} mm, rejected views {sorted(fused.rejected_views)}"
        )
        for name, s, elapsed in (("grid", surface, seconds), ("poisson", poisson, poisson_s)):
            samples = sample_surface(s.vertices, s.triangles, 20000, np.random.default_rng(1))
            off = np.abs(distance_to_front_surface(mesh, samples))
            print(
                f"   {name:8s} area {s.area_m2:.4f} m2 ({100 * (s.area_m2 / mesh.area_m2() - 1):+.2f} %), "
                f"to true surface mean {1000 * off.mean():.2f} mm max {1000 * off.max():.2f} mm, "
                f"{'fusion + ' if name == 'grid' else ''}surface{' + volume' if name == 'grid' else ''} "
                f"{elapsed:.3f} s (budget 2 s)"
            )
        print(f"   volume {volume:.4f} m3 (30 mm layer less 4 mm bars at 80 mm)")


if __name__ == "__main__":
    main()
