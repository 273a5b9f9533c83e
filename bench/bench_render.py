"""Render time of one simulated 640x480 Helios frame on one core (median of repeated renders), and the
simulator's calibration figures against the paper (docs/simulator.md quotes them)."""

from __future__ import annotations

import functools
import statistics
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from drivers.sim.render import SimFrame


def _median_s(render: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        render()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def main(repeats: int = 5) -> None:
    from drivers.sim.optics import helios_camera_model
    from drivers.sim.render import raycasting_scene, render_frame
    from drivers.sim.scenes import scene_by_name

    camera = helios_camera_model()
    rng = np.random.default_rng(0)
    cases = [
        ("mesh_planar at 0.6 m (default scene)", "mesh_planar", 0.6, {}),
        ("mesh_planar at 1.4 m (most edge pixels)", "mesh_planar", 1.4, {}),
        ("mesh_curved with clutter at 0.8 m", "mesh_curved", 0.8, {"clutter": True}),
        ("checkerboard at 1.0 m", "checkerboard", 1.0, {}),
    ]
    for label, name, distance, overrides in cases:
        scene = scene_by_name(name, **overrides)
        started = time.perf_counter()
        raycasting_scene(scene)
        build_s = time.perf_counter() - started
        pose = scene.camera_pose(distance, 10.0)
        render_frame(scene, camera, pose, rng=rng)  # warm the ray caches
        median = _median_s(functools.partial(render_frame, scene, camera, pose, frames=10, rng=rng), repeats)
        edges = _hit_fraction(render_frame(scene, camera, pose, rng=rng)).max(axis=0) < 1
        print(f"   render one frame, {label}: median {median * 1000:.0f} ms "
              f"(scene build {build_s * 1000:.0f} ms once; {edges.mean():.1%} of pixels see two surfaces)")  # fmt: skip
    scene = scene_by_name("mesh_planar")
    pose = scene.camera_pose(0.6, 10.0)
    uniform = _median_s(lambda: render_frame(scene, camera, pose, rng=rng, adaptive=False, samples=5), 1)
    print(f"   reference: uniform 5x5 rays in every pixel, mesh_planar at 0.6 m: median {uniform * 1000:.0f} ms")

    fidelity()


def _hit_fraction(frame: SimFrame) -> NDArray[np.float32]:
    """The frame's per-object hit fractions (render_frame always sets them)."""
    if frame.hit_fraction is None:
        raise RuntimeError("render_frame returned no hit fractions")
    return frame.hit_fraction


def _plane_rmse_m(points: np.ndarray) -> float:
    centred = points - points.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][2]
    return float(np.sqrt(np.mean((centred @ normal) ** 2)))


def fidelity() -> None:
    """The figures the simulator is calibrated on (paper Sect. 3 and 5, Helios data sheet)."""
    from drivers.sim.optics import helios_camera_model
    from drivers.sim.render import render_frame
    from drivers.sim.scenes import Backdrop, Scene, scene_by_name

    camera = helios_camera_model()
    v, u = np.indices((camera.height, camera.width))
    wall = Scene([Backdrop(0.0, 0.85)], "wall", np.eye(4), 1.0)
    pose = wall.camera_pose()
    noisy = render_frame(wall, camera, pose, rng=np.random.default_rng(1)).depth_m
    clean = render_frame(wall, camera, pose, noise=False).depth_m
    centre = np.s_[200:280, 280:360]
    print(
        f"   precision, white wall at 1 m, one frame: {np.std((noisy - clean)[centre]) * 1000:.2f} mm (Helios ~2.5 mm)"
    )
    for distance in (0.4, 1.0, 1.4):
        print(f"   4 mm bar at {distance:.1f} m: {0.004 * camera.fx / distance:.1f} px across (paper Fig. 6)")
    print("   mixed pixels, mesh at 0.4 m, wall (reflectivity 0.95) d behind, 10 frames:")
    print("     d [m]   plane-fit RMSE of whole-rebar pixels [mm]   crossing depth bias: mean, middle - edges [mm]")
    for background_m in (0.4, 0.6, 1.0, 1.4, 1.8, 2.0, 3.0):
        scene = scene_by_name("mixed_pixel", background_m=background_m)
        frame = render_frame(scene, camera, scene.camera_pose(0.4), frames=10, rng=np.random.default_rng(2))
        z = frame.depth_m
        points = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], -1)
        on_mesh = np.isfinite(z) & (_hit_fraction(frame)[scene.objects.index(scene.mesh)] >= 0.99)
        pixels = np.round(frame.truth["grid_pixels"]).astype(int)
        error = z[pixels[:, 1], pixels[:, 0]] - frame.truth["grid_points_m"][:, 2]
        radius_px = np.linalg.norm(frame.truth["grid_pixels"] - [camera.cx, camera.cy], axis=1)
        bowl = np.nanmean(error[radius_px < 120]) - np.nanmean(error[radius_px > 200])
        print(f"     {background_m:4.1f}    {_plane_rmse_m(points[on_mesh]) * 1000:6.1f}"
              f"                                      {np.nanmean(error) * 1000:5.1f}, "
              f"{bowl * 1000:4.1f}")  # fmt: skip
    print("     (paper: ~30 mm at 0.6 m, ~6 mm at 2 m; negligible beyond 1.8 m)")


if __name__ == "__main__":
    main()
