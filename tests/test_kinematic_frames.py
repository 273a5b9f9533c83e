"""KinematicError.frame_parts: the arm errors no reported pose can tell from a change of base or flange frame."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl import kinematics
from cellctl.geometry import transform_difference


def test_frame_parts_split_the_arm_error_exactly_into_base_frame_flange_frame_and_the_rest():
    error = kinematics.KinematicError.draw(np.random.default_rng(7), 0.3e-3, 0.3e-3)
    base, flange, rest = error.frame_parts()
    poses = kinematics.READY_JOINTS_RAD + np.random.default_rng(8).uniform(-0.8, 0.8, (20, 6))
    assert np.allclose(error.true_flange(poses), base @ rest.true_flange(poses) @ flange, atol=1e-12)
    # base: c1 along z and the joint-1 offset about z; flange: c4 and the joint-6 offset, likewise
    assert np.isclose(base[2, 3], error.lengths_m[2]) and np.isclose(flange[2, 3], error.lengths_m[5])
    assert np.isclose(np.arctan2(base[1, 0], base[0, 0]), error.offsets_rad[0])
    assert np.isclose(np.arctan2(flange[1, 0], flange[0, 0]), error.offsets_rad[5])
    assert rest.lengths_m[2] == rest.lengths_m[5] == rest.offsets_rad[0] == rest.offsets_rad[5] == 0.0
    assert rest.lengths_m[0] == error.lengths_m[0] and rest.offsets_rad[2] == error.offsets_rad[2]
    # the rest still varies with the pose (what a camera on the arm sees move), the parts do not
    moved = [transform_difference(kinematics.fk(q), rest.true_flange(q))[0] for q in poses]
    assert np.ptp(moved) > 1e-5


def test_the_demo_scores_the_grid_points_in_the_world_and_in_the_controllers_base_frame(tmp_path):
    from types import SimpleNamespace

    from cellctl.cell.demo import score
    from cellctl.formats import write_json
    from cellctl.geometry import apply_transform, invert_transform

    pitch = 0.08
    xx, zz = np.meshgrid(np.arange(5) * pitch, 0.9 + np.arange(4) * pitch)
    truth = np.c_[np.full(xx.size, 1.4), xx.ravel(), zz.ravel()]  # a mesh 1.4 m ahead, in the world frame
    arm = kinematics.KinematicError((0.0, 0.0, 0.4e-3, 0.0, 0.0, 0.1e-3), (0.2e-3, 0.1e-3, 0.0, 0.0, 0.0, 0.0))
    base, _, _ = arm.frame_parts()
    seen = apply_transform(invert_transform(base), truth)  # what a perfect cell measures with this arm
    write_json(tmp_path / "grid_points_refined.json", {"grid_points_m": seen.tolist()})
    scene = SimpleNamespace(truth=lambda: {"grid_points_m": truth, "pitch_m": pitch, "area_m2": 0.1}, spec="grid")
    record = {"results": {}, "timings": {}}
    figures = score(tmp_path, record, scene, 0.0, arm)
    shift_mm = np.linalg.norm(seen - truth, axis=1) * 1000  # 0.4 mm up and 0.2 mrad about z at 1.4-1.7 m
    assert figures["grid_points_found"] == len(truth)
    assert figures["rmse_mm"] == pytest.approx(np.sqrt(np.mean(shift_mm**2)), rel=1e-9)
    assert figures["rmse_mm"] > 0.4
    assert figures["rmse_controller_frame_mm"] < 1e-9
    assert "rmse_controller_frame_mm" not in score(tmp_path, record, scene, 0.0)


@pytest.mark.parametrize("seed", ["-1", str(2**32)])
def test_a_demo_seed_out_of_range_is_one_line_before_anything_starts(seed, tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    result = subprocess.run(
        [sys.executable, "-m", "cellctl.cli", "demo", "--out", str(tmp_path / "out"), "--seed", seed],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert (
        result.stderr.strip().splitlines()[-1]
        == f"cellctl demo: --seed must be between 0 and 4294967295 (sim.seed), got {seed}"
    )
    assert not (tmp_path / "out").exists()
