"""Hand-eye under a real cell's errors (simdata.simulate_corner_views): an arm off its model by a sigma
drawn per seed within 0.1-0.4 mm / mrad per kinematic parameter, camera.json 0.1-0.5 % off in focal
length, ~1 px in the principal point, k1/k2 residuals, three gross corner errors.
bench/bench_calibrate_coverage.py measures coverage over 50 such calibrations; these seeds check the
same on a few, deterministically."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.calibration.handeye import ViewObservation, pnp, solve
from cellctl.geometry import matrix_to_rotvec
from simdata.calib_dataset import simulate_corner_views


def _solve(seed: int, mount: str, robot_model: bool):
    sim = simulate_corner_views(seed, mount)
    views = [ViewObservation(name, tcp, d, *pnp(d, sim.camera)) for name, tcp, d in sim.views]
    result = solve(views, sim.camera, mount, robot_model=robot_model)
    estimate, truth = result.camera_transform, sim.camera_transform
    error = np.r_[estimate[:3, 3] - truth[:3, 3], matrix_to_rotvec(truth[:3, :3].T @ estimate[:3, :3])]
    sigma = np.r_[result.sigma_translation_m, result.sigma_rotation_rad]
    return result, sim, error, sigma


@pytest.mark.parametrize("mount", ["eye_in_hand", "eye_to_hand"])
@pytest.mark.parametrize("robot_model", [True, False])
def test_the_error_under_a_real_cells_errors_lies_within_three_sigma(mount, robot_model):
    result, sim, error, sigma = _solve(3010, mount, robot_model)
    assert np.all(np.abs(error) < 3 * sigma), (error / sigma).round(2)
    # the gross corners are found and dropped, the focal length recovered from the views
    assert result.noise["corners_rejected"] >= sim.outliers
    assert result.camera is not None and abs(result.camera.fx / sim.true_camera.fx - 1) < 0.001


def test_the_robot_model_brings_the_mount_within_a_millimetre_and_a_milliradian():
    for seed in (3011, 3012):
        _, _, error, _ = _solve(seed, "eye_in_hand", True)
        assert np.linalg.norm(error[:3]) < 1e-3 and np.linalg.norm(error[3:]) < 1e-3


def test_the_arms_kinematic_sigma_is_estimated_from_the_views():
    """A good arm and a bad one (0.1 vs 0.4 mm / mrad per parameter) get their own kinematic sigma,
    not the spec's 0.3 for both: the spec only weighs as KINEMATIC_PRIOR_DOF observations."""
    estimates = []
    for level in (0.1e-3, 0.4e-3):
        sim = simulate_corner_views(3013, "eye_in_hand", kinematic_sigma=(level, level))
        views = [ViewObservation(name, tcp, d, *pnp(d, sim.camera)) for name, tcp, d in sim.views]
        result = solve(views, sim.camera, "eye_in_hand", robot_model=True)
        lengths = float(np.sqrt(np.mean(np.square(sim.robot_error.lengths_m))))
        estimates.append((result.noise["kinematic_length_mm"] * 1e-3, lengths))
        if level < 0.2e-3:  # the views cannot see the flange length c4: its prior is the arm's sigma, in tz
            sigma_c4 = result.noise["kinematic_length_mm"] * 1e-3
            assert sigma_c4 < 0.25e-3 and result.sigma_translation_m[2] > sigma_c4, result.sigma_translation_m
    (good, good_true), (bad, bad_true) = estimates
    assert bad > 1.5 * good
    assert 0.5 < bad / bad_true < 1.6 and good < 0.3e-3


def test_poses_that_disagree_with_their_images_are_flagged_and_the_sigma_says_so():
    """Poses off by 4 mm / 10 mrad per axis (read while the robot moved): issue 13's real set showed a
    PnP difference of 7 mm / 18 mrad with a sigma of 0.27 mm. Now the per-pose sigma is estimated, a
    warning names the disagreement, and the sigma covers the error it causes."""
    sim = simulate_corner_views(3015, "eye_to_hand", robot_sigma=(4e-3, 10e-3))
    views = [ViewObservation(name, tcp, d, *pnp(d, sim.camera)) for name, tcp, d in sim.views]
    result = solve(views, sim.camera, "eye_to_hand", robot_model=True)
    assert any("poses and images disagree" in w for w in result.warnings)
    assert 2.5 < result.noise["robot_mm"] < 6.0 and 6.0 < result.noise["robot_mrad"] < 15.0
    estimate, truth = result.camera_transform, sim.camera_transform
    error = np.r_[estimate[:3, 3] - truth[:3, 3], matrix_to_rotvec(truth[:3, :3].T @ estimate[:3, :3])]
    sigma = np.r_[result.sigma_translation_m, result.sigma_rotation_rad]
    assert np.all(np.abs(error) < 3 * sigma) and np.min(sigma[:3]) > 1e-3
    # the robust pass rejects corners against the pose error the views show, not the repeatability:
    # the three drawn gross corners are caught and no good one is dropped (session 5 dropped 30 of 1080)
    dropped = {(image, j) for image, ids in result.corners_rejected_ids.items() for j in ids}
    gross = {(sim.views[i][0], j) for i, j in sim.outlier_corners}
    assert len(gross) == 3 and gross <= dropped and dropped == gross, (sorted(gross), sorted(dropped))


def test_a_camera_json_without_the_lens_distortion_is_named_in_a_warning():
    """camera.json with k1 = k2 = 0 for a lens with k1 -0.09: the views pull k1 far beyond its prior
    (0.02), and the warning says which intrinsic and by how much; the right camera.json gives none."""
    import dataclasses

    sim = simulate_corner_views(3015, "eye_in_hand")
    views = [ViewObservation(name, tcp, d, *pnp(d, sim.camera)) for name, tcp, d in sim.views]
    assert not any("intrinsics" in w for w in solve(views, sim.camera, "eye_in_hand").warnings)
    bare = dataclasses.replace(sim.camera, distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
    views = [ViewObservation(name, tcp, d, *pnp(d, bare)) for name, tcp, d in sim.views]
    warnings = [w for w in solve(views, bare, "eye_in_hand").warnings if "camera.json's intrinsics" in w]
    assert len(warnings) == 1 and "k1 -0.0" in warnings[0], warnings


def test_swapped_robot_poses_are_rejected_by_name_not_counted_as_used():
    """Two views with their tcp swapped (hostile5 F5): the robust pass zeroes their corners; they must be
    listed in rejected with the disagreement, left out of views_used and the PnP difference's mean."""
    sim = simulate_corner_views(3016, "eye_to_hand")
    views = [ViewObservation(name, tcp, d, *pnp(d, sim.camera)) for name, tcp, d in sim.views]
    views[2], views[3] = (
        ViewObservation(views[2].image, views[3].tcp_in_base, views[2].detection, views[2].target_in_camera, 0.1),
        ViewObservation(views[3].image, views[2].tcp_in_base, views[3].detection, views[3].target_in_camera, 0.1),
    )
    result = solve(views, sim.camera, "eye_to_hand", robot_model=True)
    named = {r["image"]: r["reason"] for r in result.rejected}
    assert set(named) == {views[2].image, views[3].image}, named
    assert all("robot pose and image disagree" in reason for reason in named.values())
    assert result.views_used == len(views) - 2
    assert result.to_json()["pnp_difference"]["mean_position_mm"] < 2.0


def test_poses_in_metres_are_refused_naming_pos_mm():
    """Eye-to-hand poses.json with pos_mm holding metres (hostile5 F1: calibrated 1.9 m off, exit 0)."""
    from cellctl.errors import CalibrationError

    sim = simulate_corner_views(3016, "eye_to_hand")
    views = []
    for name, tcp, d in sim.views:
        metres = tcp.copy()
        metres[:3, 3] /= 1000.0
        views.append(ViewObservation(name, metres, d, *pnp(d, sim.camera)))
    with pytest.raises(CalibrationError, match="pos_mm must be millimetres"):
        solve(views, sim.camera, "eye_to_hand", robot_model=True)


def test_a_sigma_resting_on_few_degrees_of_freedom_is_widened_to_the_student_t_interval():
    """A variance the data alone estimated (the robot poses', ~10 dof with 20 views) makes the error
    Student-t distributed: 3 sigma must be t's 99.73 % interval (t_10: 4.09 / 3 = 1.36 x the sigma),
    one of pixels (thousands of dof) or a stated prior is not widened; mixed, Satterthwaite's nu."""
    from scipy.stats import norm, t

    from cellctl.calibration.refine import _tail_factors

    ones = np.ones(12)
    dof = {"pixel": 3000.0, "robot_translation": 10.0, "intrinsics": np.inf, "kinematic_length": 5.0}
    robot = _tail_factors({"robot_translation": ones, "pixel": 0 * ones}, dof)
    assert robot == pytest.approx(t.ppf(0.99865, 10) / norm.ppf(0.99865) * ones)
    assert _tail_factors({"pixel": ones}, dof) == pytest.approx(ones, abs=2e-3)
    assert np.all(_tail_factors({"intrinsics": ones, "kinematic_length": ones}, dof) == 1.0)
    nu = 4.0 / (1.0 / 10.0 + 1.0 / 3000.0)  # equal parts: (1 + 1)^2 / (1/10 + 1/3000)
    mixed = _tail_factors({"robot_translation": ones, "pixel": ones}, dof)
    assert mixed == pytest.approx(t.ppf(0.99865, nu) / norm.ppf(0.99865) * ones)
