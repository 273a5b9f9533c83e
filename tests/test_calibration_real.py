"""The real eye-in-hand set (tests/data/real_eye_in_hand_circlegrid, see its NOTICE.md): 15 images of a
10 x 10 modified circle grid, nominal intrinsics, no ground truth. The source project's own bar: on
average over the views, the calibration's camera-to-target pose within 20 mm and 3 degrees of each
view's PnP solution."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from cellctl.calibration.handeye import calibrate
from cellctl.cli import main
from cellctl.formats import read_calibration_dataset

SOURCE_BAR_MM = 20.0
SOURCE_BAR_MRAD = np.radians(3.0) * 1000


@pytest.fixture(scope="module")
def real(fixtures_dir):
    return read_calibration_dataset(fixtures_dir / "real_eye_in_hand_circlegrid")


@pytest.fixture(scope="module")
def result(real):
    return calibrate(real)


def test_the_real_set_calibrates_within_the_source_bar_with_a_sigma_that_covers_its_pnp_difference(result):
    payload = result.to_json()
    assert result.views_used == 15 and result.rejected == []
    assert result.reprojection_rms_px < 0.5  # the source asks < 1.5 px
    difference = payload["pnp_difference"]
    assert difference["mean_position_mm"] < 0.5 * SOURCE_BAR_MM
    assert difference["mean_orientation_mrad"] < 0.5 * SOURCE_BAR_MRAD
    # The poses and images of this set disagree by centimetres (its source's loose bar says the same):
    # the robot sigma the views support is mm-sized, and the mount's sigma is of the PnP difference's size.
    assert result.noise["robot_mm"] > 2.0
    sigma_mm = float(np.linalg.norm(result.sigma_translation_m)) * 1000
    assert 0.3 * difference["mean_position_mm"] < sigma_mm < 10 * difference["mean_position_mm"]
    # the nominal 550 px is not this camera's focal length; the views determine it to about 0.3 %
    intrinsics = payload["intrinsics"]
    assert 530 < intrinsics["fx"] < 548 and intrinsics["sigma"]["fx"] < 2.0


def test_the_data_say_the_dots_are_25_4_mm_apart_not_the_printed_20_mm(real, result):
    """At 20 mm the robot's translations and the views' disagree in scale by a quarter: refused in one
    line naming target.json's spacing_m and the spacing the robot's translations give (hostile6 F5: it
    calibrated with exit 0, the camera 165 mm off); at 25.4 mm they agree within 3 %."""
    from cellctl.calibration.handeye import observe, robot_scale
    from cellctl.errors import CalibrationError

    scale, sd = robot_scale(observe(real)[0], result)
    assert abs(scale - 1.0) < 0.03 and sd < 0.03, (scale, sd)
    target = dataclasses.replace(real.target, square_m=0.020)
    with pytest.raises(CalibrationError, match=r"target.json: spacing_m 0.02 m disagrees with the robot") as raised:
        calibrate(dataclasses.replace(real, target=target))
    said = float(str(raised.value).split("features ")[1].split(" m apart")[0])
    assert 0.024 < said < 0.027, raised.value


def test_cellctl_calibrate_reports_the_noise_and_the_intrinsics_of_the_real_set(fixtures_dir, tmp_path, capsys):
    folder = tmp_path / "real"
    shutil.copytree(fixtures_dir / "real_eye_in_hand_circlegrid", folder)
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(folder), "--json", str(out)]) == 0
    err = capsys.readouterr().err
    assert "PnP difference" in err and "per robot pose" in err
    payload = json.loads(out.read_text())
    assert set(payload["noise"]) == {"pixel_px", "robot_mm", "robot_mrad", "corners_rejected"}
    assert payload["views_used"] == 15 and len(payload["sigma"]["translation_m"]) == 3


@pytest.mark.parametrize("robot_model", [False, True])
def test_the_robust_pass_keeps_the_real_sets_good_corners_though_its_poses_disagree(real, result, robot_model):
    """This set's poses and images disagree by ~12 mm per pose. The robust pass rejects corners against
    the pose error the views show (refine._robust_pass), not the robot's repeatability: the corners it
    drops are few and the worst of each view's own PnP fit (session 5 with the robot model: 36 dropped,
    own-PnP residuals 0.07-0.97 px around a median of 0.29, i.e. ordinary corners)."""
    from cellctl.calibration.handeye import observe, pnp
    from cellctl.calibration.refine import project
    from cellctl.geometry import apply_transform

    solved = calibrate(real, robot_model=True) if robot_model else result
    assert solved.camera is not None
    kept, dropped = [], []
    for o in observe(real)[0]:
        own, _ = pnp(o.detection, solved.camera)
        pixels = project(apply_transform(own, o.detection.points_target), solved.camera)
        residual = np.linalg.norm(pixels - o.detection.pixels, axis=1)
        out = np.isin(o.detection.ids, solved.corners_rejected_ids[o.image])
        kept += residual[~out].tolist()
        dropped += residual[out].tolist()
    assert 0 < len(dropped) <= 0.01 * (len(kept) + len(dropped)), len(dropped)
    assert min(dropped) > np.percentile(kept, 99), (sorted(dropped), np.percentile(kept, 99))


@pytest.mark.parametrize("copy", [False, True])
def test_a_view_listed_twice_is_refused_not_counted_as_new_data(fixtures_dir, tmp_path, capsys, copy):
    """hostile6 F4: the 15 real views listed twice calibrated with exit 0 and sigma 8-9 mm for the
    15 views' 9-14 (as if the copies were new data). The same image twice, or a byte-identical copy
    under another name, is refused in one line naming poses.json's entries."""
    folder = tmp_path / "dup"
    shutil.copytree(fixtures_dir / "real_eye_in_hand_circlegrid", folder)
    data = json.loads((folder / "poses.json").read_text())
    extra = dict(data["poses"][0])
    if copy:
        shutil.copy(folder / extra["image"], folder / "copy.png")
        extra["image"] = "copy.png"
    data["poses"].append(extra)
    (folder / "poses.json").write_text(json.dumps(data))
    assert main(["calibrate", str(folder)]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    n = len(data["poses"]) - 1
    expected = f"poses[{n}]'s image copy.png is a copy of poses[0]'s" if copy else f"poses[{n}] repeats poses[0]"
    assert expected in line and "poses.json" in line, line
