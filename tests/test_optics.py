"""The camera's optics measured from checkerboard captures (cellctl.calibration.optics, `cellctl optics`).

tests/data/checkerboard_captures holds six captures from an independent ToF renderer (0.6, 0.9 and
2.2 m, a wall behind the board) with the optics it used in truth/checkerboard_captures.json: a lens
blur of 0.5 px on the complex signal, 2 % stray light in a 20 px halo. The measurement must recover
another renderer's lens, not only this simulator's; this simulator's renders with a softer lens
check it away from the fixture's one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cellctl.calibration.optics import measure_optics
from cellctl.cli import main
from cellctl.errors import FormatError
from cellctl.formats import CameraModel, Capture, TargetSpec, read_capture, read_json, write_capture

# tolerances: the blur to 0.03 px (the fixture reads 0.493 for its 0.5: the renderers' pixel
# integration differs by that much; a 0.03 px error moves the unmixed depth at 1 m by ~0.3 mm);
# the share to 0.6 points (the captures' spread is 0.3-0.8 points at 2 %)
PSF_TOLERANCE_PX = 0.03
SHARE_TOLERANCE = 0.006
# the distance error to 0.5 mm (the board's plane from its corners is good to 0.2-0.4 mm at 0.5-1.5 m)
DISTANCE_TOLERANCE_M = 0.0005


def fixture_captures(fixtures_dir: Path) -> tuple[list[Capture], TargetSpec]:
    root = fixtures_dir / "checkerboard_captures"
    target = TargetSpec.from_dict(read_json(root / "target.json", "target.json"), root / "target.json")
    return [read_capture(folder) for folder in sorted(root.iterdir()) if folder.is_dir()], target


def test_optics_recover_the_independent_renderers_lens(fixtures_dir: Path) -> None:
    truth = json.loads((fixtures_dir / "truth" / "checkerboard_captures.json").read_text())
    captures, target = fixture_captures(fixtures_dir)
    estimate = measure_optics(captures, target)
    assert abs(estimate.psf_sigma_px - truth["psf_sigma_px"]) < PSF_TOLERANCE_PX
    assert abs(estimate.stray_share - truth["stray_share"]) < SHARE_TOLERANCE
    assert 0.5 * truth["halo_sigma_px"] <= estimate.halo_sigma_px <= 2.0 * truth["halo_sigma_px"]
    # the uncertainties are stated and not absurd
    assert 0 < estimate.psf_sigma_sd_px < PSF_TOLERANCE_PX
    assert 0 < estimate.stray_share_sd < SHARE_TOLERANCE
    # the near captures show only part of the board: their edges were used all the same
    assert all(record.edges >= 20 for record in estimate.captures)
    # that renderer has no distance error: against the board's plane from its corners the depth reads
    # true within DISTANCE_TOLERANCE_M over the distances the captures cover
    assert estimate.distance_error is not None
    table = np.array(estimate.distance_error)
    assert table[0, 0] < 0.7 and table[-1, 0] > 1.3
    assert np.abs(table[:, 1]).max() < DISTANCE_TOLERANCE_M and np.all(table[:, 2] > 0)


def _rendered_board_captures(
    psf: float, share: float, halo: float, seed: int, views: list[tuple[float, float]]
) -> list[Capture]:
    """This simulator's A1 checkerboard, 1 m in front of a wall, rendered with the given lens from each
    (distance m, angle deg) view, 10 frames each."""
    from drivers.sim.optics import helios_camera_model
    from drivers.sim.render import render_capture
    from drivers.sim.scenes import scene_by_name

    scene = scene_by_name("checkerboard", background_m=1.0)
    rng = np.random.default_rng(seed)
    return [
        render_capture(
            scene,
            helios_camera_model(),
            scene.camera_pose(distance, angle),
            f"{k:02d}",
            frames=10,
            rng=rng,
            psf_sigma_px=psf,
            stray_fraction=share,
            stray_sigma_px=halo,
        )[0]
        for k, (distance, angle) in enumerate(views)
    ]


@pytest.mark.slow
def test_optics_recover_a_soft_lens_of_this_simulator(tmp_path: Path) -> None:
    from drivers.sim.scenes import CHECKERBOARD_A1

    psf, share, halo = 0.8, 0.04, 30.0
    captures = _rendered_board_captures(psf, share, halo, 7, [(0.6, 10.0), (0.9, -15.0), (1.3, 5.0)])
    estimate = measure_optics(captures, CHECKERBOARD_A1)
    assert abs(estimate.psf_sigma_px - psf) < PSF_TOLERANCE_PX
    assert abs(estimate.stray_share - share) < SHARE_TOLERANCE
    # this simulator's wiggle (1 mm, four periods per 6 m range) is measured, not zero
    from drivers.sim.tof import ToFPhysics, wiggle_error_m

    physics = ToFPhysics()
    assert estimate.distance_error is not None
    table = np.array(estimate.distance_error)
    truth = wiggle_error_m(table[:, 0], physics.wiggle_m, physics.unambiguous_range_m)
    # (three captures: where one ends and the next begins a bin reads up to 0.9 mm off)
    assert np.sqrt(np.mean((table[:, 1] - truth) ** 2)) < DISTANCE_TOLERANCE_M
    assert np.abs(table[:, 1] - truth).max() < 2 * DISTANCE_TOLERANCE_M
    assert np.ptp(table[:, 1]) > 0.001


def test_cellctl_optics_writes_camera_json_keys(fixtures_dir: Path, tmp_path: Path) -> None:
    root = fixtures_dir / "checkerboard_captures"
    out, table_out = tmp_path / "optics.json", tmp_path / "distance_error.json"
    with contextlib.redirect_stderr(io.StringIO()) as err:
        code = main(
            ["optics", str(root / "02"), str(root / "04"), "--json", str(out), "--distance-error", str(table_out)]
        )
    assert code == 0, err.getvalue()
    scalars = json.loads(out.read_text())
    # the contract's object: camera.json keys with scalar values; the table goes to its own file
    assert set(scalars) == {"psf_sigma_px", "psf_sigma_sd_px", "stray_share", "stray_share_sd", "halo_sigma_px"}
    assert all(isinstance(value, float) for value in scalars.values())
    keys = {**scalars, **json.loads(table_out.read_text())}
    assert set(keys) == {*scalars, "distance_error"}
    assert "lens blur" in err.getvalue()
    # merged into a capture's camera.json they are what extraction reads
    camera_json = json.loads((root / "02" / "camera.json").read_text())
    camera = CameraModel.from_dict({**camera_json, **keys}, Path("camera.json"))
    assert camera.psf_sigma_px == keys["psf_sigma_px"] and camera.stray_share == keys["stray_share"]
    assert camera.halo_sigma_px == keys["halo_sigma_px"]
    assert camera.distance_error is not None and len(camera.distance_error) == len(keys["distance_error"]["distance_m"])
    assert CameraModel.from_dict(camera.to_dict(), Path("camera.json")) == camera
    # a malformed table is one line naming the field
    for bad in ({"distance_m": [1.0, 0.9], "error_m": [0, 0], "sd_m": [0, 0]}, {"distance_m": [1.0]}):
        with pytest.raises(FormatError, match="distance_error") as raised:
            CameraModel.from_dict({**camera_json, "distance_error": bad}, Path("camera.json"))
        assert len(str(raised.value).splitlines()) == 1


def test_extraction_takes_the_measured_distance_error_off_every_pixel() -> None:
    from cellctl.perception.depth import corrected_depth, inverse_cosine_image
    from drivers.sim.optics import helios_camera_model

    camera = dataclasses.replace(helios_camera_model(), distance_error=((0.5, 0.001, 1e-4), (1.5, -0.001, 1e-4)))
    depth = np.full((camera.height, camera.width), 1.0, np.float32)
    depth[0, 0] = np.nan
    corrected = corrected_depth(depth, camera)
    ray = inverse_cosine_image(camera)  # z = 1 m: the ray length is 1 / cos
    expected = (ray - np.interp(ray, [0.5, 1.5], [0.001, -0.001])) / ray
    assert np.isnan(corrected[0, 0])
    assert np.allclose(corrected[1:, 1:], expected[1:, 1:], atol=2e-6)
    assert corrected_depth(depth, helios_camera_model()) is depth  # none measured: unchanged
    # beyond the measured distances nothing is taken off (the error is periodic: no extrapolation)
    near = dataclasses.replace(camera, distance_error=((0.9, 0.0014, 1e-4), (1.2, 0.001, 1e-4)))
    at_04 = np.full_like(depth, 0.4)
    assert np.array_equal(corrected_depth(at_04, near)[1:, 1:], at_04[1:, 1:])


def test_cellctl_optics_bad_input_is_one_line(fixtures_dir: Path, tmp_path: Path) -> None:
    capture = tmp_path / "captures" / "00"
    shutil.copytree(fixtures_dir / "checkerboard_captures" / "00", capture)
    for argv, expected in (
        (["optics", str(capture)], "no target.json"),
        (["optics", str(tmp_path / "missing")], "no target.json"),
    ):
        with contextlib.redirect_stderr(io.StringIO()) as err:
            assert main(argv) == 2
        assert expected in err.getvalue() and len(err.getvalue().strip().splitlines()) == 1
    (tmp_path / "captures" / "target.json").write_text(
        json.dumps(
            {"kind": "charuco", "squares": [12, 9], "square_m": 0.065, "marker_m": 0.048, "dictionary": "DICT_6X6_250"}
        )
    )
    with contextlib.redirect_stderr(io.StringIO()) as err:
        assert main(["optics", str(capture)]) == 2
    assert "checkerboard" in err.getvalue() and len(err.getvalue().strip().splitlines()) == 1
    # a capture that shows no board
    blank = tmp_path / "captures" / "blank"
    flat = read_capture(capture)
    write_capture(blank, dataclasses.replace(flat, intensity=np.full_like(flat.intensity, 1000)))
    (tmp_path / "captures" / "target.json").write_text(
        json.dumps({"kind": "checkerboard", "inner_corners": [11, 8], "square_m": 0.065})
    )
    with contextlib.redirect_stderr(io.StringIO()) as err:
        assert main(["optics", str(blank)]) == 2
    assert "no checkerboard corners" in err.getvalue() and len(err.getvalue().strip().splitlines()) == 1


def test_the_calibrate_step_keeps_the_optics_it_measures_for_later_captures(fixtures_dir: Path) -> None:
    from cellctl.cell.steps import _measure_optics

    class Context:  # the StepContext parts _measure_optics uses
        def __init__(self) -> None:
            self.data: dict[str, dict[str, dict[str, Any]]] = {}
            self.lines: list[str] = []

        def timed(self, name: str) -> contextlib.nullcontext[None]:
            return contextlib.nullcontext()

        def log(self, message: str, level: str = "INFO") -> None:
            self.lines.append(message)

    captures, target = fixture_captures(fixtures_dir)
    ctx = Context()
    keys = _measure_optics(ctx, "cam0", captures[2:4], target)  # type: ignore[arg-type]
    assert ctx.data["optics"]["cam0"] == keys and abs(keys["psf_sigma_px"] - 0.5) < PSF_TOLERANCE_PX
    assert "lens blur" in ctx.lines[-1]
    # the distance error too: the capture step writes it into every later capture's camera.json
    from cellctl.cell.devices import measured_distance_error

    rows = measured_distance_error(keys, "optics of cam0")
    assert rows is not None and [row[0] for row in rows] == keys["distance_error"]["distance_m"]
    assert measured_distance_error({"psf_sigma_px": 0.5}, "optics of cam0") is None
    charuco = TargetSpec("charuco", 0.065, squares=(12, 9), marker_m=0.048, dictionary="DICT_6X6_250")
    assert _measure_optics(Context(), "cam0", captures[2:4], charuco) == {}  # type: ignore[arg-type]


def test_a_partial_grid_across_skipped_squares_is_no_grid() -> None:
    from cellctl.calibration.optics import evenly_spaced

    # a board tilted in perspective: spacings shrink smoothly from 112 to 68 px along a row
    steps = np.cumsum([0.0, 112, 102, 94, 86, 79, 74, 68])
    rows = np.arange(4) * 90.0
    grid = np.stack(np.meshgrid(100 + steps, 50 + rows), axis=-1)
    assert evenly_spaced(grid) and evenly_spaced(grid.transpose(1, 0, 2))
    # what findChessboardCornersSB gave for a (5, 4) sub-grid at 0.4 m, 15 deg: two squares skipped
    skipped = np.stack(np.meshgrid(100 + np.cumsum([0.0, 196, 165, 74, 68]), 50 + rows), axis=-1)
    assert not evenly_spaced(skipped) and not evenly_spaced(skipped.transpose(1, 0, 2))


def test_the_distance_errors_sd_is_the_scatter_between_captures() -> None:
    from cellctl.calibration.optics import ERROR_BIN_M, distance_error_table

    # captures whose planes are each off by their own offset (0.3 mm sd) while their pixels' formal
    # error is 0.01 mm: a table's sd must be the offsets' scatter over sqrt(captures), not the formal
    rng = np.random.default_rng(5)
    plane_sd, formal = 0.0003, 0.00001
    z_scores, ratios = [], []
    for _ in range(200):
        per_capture = []
        for first in (16, 16, 17, 18, 36, 38, 39, 40, 40, 41):  # near (0.4 m) and ~1 m captures, 4 bins each
            offset = rng.normal(0.0, plane_sd)
            per_capture.append({b: (offset + rng.normal(0.0, formal), formal, 5000) for b in range(first, first + 4)})
        table = distance_error_table(per_capture)
        assert table is not None
        for distance, error, sd in table:
            covering = sum(round(distance / ERROR_BIN_M - 0.5) in bins for bins in per_capture)
            z_scores.append(error / sd)
            ratios.append(sd / (plane_sd / np.sqrt(covering)))
    z = np.abs(np.array(z_scores))
    # a true standard uncertainty: ~68 % within 1 sd, ~95 % within 2
    assert 0.6 < np.mean(z <= 1) < 0.76 and 0.9 < np.mean(z <= 2) < 0.98
    assert 0.7 < np.median(ratios) < 1.2
    # one capture per distance: no scatter to pool, the formal error it is
    single = distance_error_table([{16: (0.001, formal, 5000), 17: (0.0012, formal, 5000)}])
    assert single is not None and all(sd == formal for _, _, sd in single)


@pytest.mark.slow
def test_near_views_of_part_of_the_board_measure_the_distance_error_at_the_refined_scans_distance() -> None:
    from drivers.sim.optics import helios_camera_model
    from drivers.sim.render import render_capture
    from drivers.sim.scenes import CHECKERBOARD_A1, scene_by_name
    from drivers.sim.tof import ToFPhysics, wiggle_error_m

    scene = scene_by_name("checkerboard", background_m=1.0)
    rng = np.random.default_rng(11)
    # 0.4-0.5 m: the board (0.78 x 0.59 m) overflows the view; the 15 deg view's (5, 4) sub-grid
    # skips squares (its plane 10 cm off): the (4, 3) one is taken
    views = [(0.4, 15.0), (0.42, -10.0), (0.48, 5.0)]
    captures = [
        render_capture(scene, helios_camera_model(), scene.camera_pose(d, a), f"{k:02d}", frames=4, rng=rng)[0]
        for k, (d, a) in enumerate(views)
    ]
    estimate = measure_optics(captures, CHECKERBOARD_A1)
    assert estimate.distance_error is not None
    table = np.array(estimate.distance_error)
    assert table[0, 0] < 0.42 and table[-1, 0] > 0.5
    physics = ToFPhysics()
    truth = wiggle_error_m(table[:, 0], physics.wiggle_m, physics.unambiguous_range_m)
    assert np.abs(table[:, 1] - truth).max() < DISTANCE_TOLERANCE_M
    assert np.ptp(table[:, 1]) > 0.0002  # the wiggle falls by 0.3 mm over these 10 cm


def test_a_capture_without_a_board_is_left_out_while_others_measure(fixtures_dir: Path) -> None:
    captures, target = fixture_captures(fixtures_dir)
    blank = dataclasses.replace(captures[2], name="blank", intensity=np.full_like(captures[2].intensity, 1000))
    estimate = measure_optics([captures[2], blank, captures[3]], target)
    assert [record.name for record in estimate.captures] == [captures[2].name, captures[3].name]
    assert abs(estimate.psf_sigma_px - 0.5) < PSF_TOLERANCE_PX


def test_captures_without_depth_or_of_another_camera_are_one_line(fixtures_dir: Path, tmp_path: Path) -> None:
    captures, target = fixture_captures(fixtures_dir)
    empty = dataclasses.replace(captures[2], name="empty", depth_m=np.zeros_like(captures[2].depth_m))
    # among good captures an empty depth image is left out; alone it is the one line
    estimate = measure_optics([empty, captures[3]], target)
    assert [record.name for record in estimate.captures] == [captures[3].name]
    root = tmp_path / "captures"
    write_capture(root / "empty", empty)
    other = dataclasses.replace(captures[3], camera=dataclasses.replace(captures[3].camera, fx=1000.0, fy=1000.0))
    write_capture(root / "other", other)
    write_capture(root / "good", captures[3])
    (root / "target.json").write_text(json.dumps({"kind": "checkerboard", "inner_corners": [11, 8], "square_m": 0.065}))
    (tmp_path / "small.json").write_text(
        json.dumps({"kind": "checkerboard", "inner_corners": [3, 2], "square_m": 0.065})
    )
    for argv, expected in (
        (["optics", str(root / "empty")], "depth.png: valid depth on 0 %"),
        (["optics", str(root / "good"), str(root / "other")], "another camera"),
        (["optics", str(root / "good"), "--target", str(tmp_path / "small.json")], "at least 3 a side"),
    ):
        with contextlib.redirect_stderr(io.StringIO()) as err:
            assert main(argv) == 2
        assert expected in err.getvalue() and len(err.getvalue().strip().splitlines()) == 1, err.getvalue()


def test_a_grid_reaching_past_the_image_keeps_its_block_inside() -> None:
    from cellctl.calibration.optics import even_part

    # 5 x 8 corners 60 px apart, the last column past a 640 px wide image (CALIB_CB_LARGER does that)
    grid = np.stack(np.meshgrid(230 + 60.0 * np.arange(8), 100 + 60.0 * np.arange(5)), axis=-1)
    assert grid[..., 0].max() > 639
    part = even_part(grid, (480, 640))
    assert part is not None and part.shape == (5, 7, 2) and part[..., 0].max() < 640 - 6
    assert even_part(grid) is grid  # without the image's shape: the grid as found


def test_the_stray_share_is_marginalised_over_the_widths_the_residual_cannot_tell_apart() -> None:
    from cellctl.calibration.optics import HALO_GRID_PX, StrayFit, stray_by_profile

    widths = np.array(HALO_GRID_PX)
    true = float(widths[np.argmin(np.abs(np.log(widths / 20.0)))])  # the grid's width nearest 20 px
    # the share read at each width falls with the width; two captures agreeing at every width
    shares = 0.02 * true / widths
    freedom = 10_000

    def tables(extra: np.ndarray) -> list[list[StrayFit]]:
        # residual variance 1 per degree of freedom at the best width; extra in units of it
        return [
            [StrayFit(float(s), 0.001, float(freedom + e), freedom) for s, e in zip(shares, extra, strict=True)]
            for _ in range(2)
        ]

    # decisive: the residual grows fast away from that width -> that width and its share, a small sd
    decisive = stray_by_profile(tables(50.0 * (np.log(widths) - np.log(true)) ** 2 * 100))
    assert decisive.halo_sigma_px == pytest.approx(true, rel=0.01)
    assert decisive.share == pytest.approx(0.02, abs=1e-4)
    assert decisive.share_sd < 0.003
    # flat: every width as likely -> the widths' shares' mean, its sd their spread (at least)
    flat = stray_by_profile(tables(np.zeros(len(widths))))
    assert flat.share == pytest.approx(float(shares.mean()), rel=1e-6)
    assert flat.share_sd >= float(shares.std())
    assert widths.min() < flat.halo_sigma_px < widths.max()


@pytest.mark.slow
def test_optics_recover_a_small_stray_share_in_a_wide_halo() -> None:
    from drivers.sim.scenes import CHECKERBOARD_A1

    # a small share (0.8 %, 27 px) read 1.3-2 % when the residual picked the narrowest widths
    share, halo = 0.008, 27.0
    captures = _rendered_board_captures(0.8, share, halo, 11, [(0.5, 10.0), (0.9, -15.0), (1.3, 5.0)])
    estimate = measure_optics(captures, CHECKERBOARD_A1)
    assert abs(estimate.stray_share - share) < 0.003
    assert abs(estimate.stray_share - share) < 3 * estimate.stray_share_sd


@pytest.mark.slow
def test_optics_recover_a_narrow_halo() -> None:
    from cellctl.calibration.optics import corner_grid, stray_by_profile, stray_fits
    from drivers.sim.scenes import CHECKERBOARD_A1

    # 3 % in a 10 px halo: the light behind the board reaches the inner squares hardly at all; fitted
    # inside the corners' hull only this read 5.0 +- 1.0 % in 8 px
    share, halo = 0.03, 10.0
    captures = _rendered_board_captures(0.64, share, halo, 5, [(0.5, 10.0), (1.5, -10.0)])
    estimate = stray_by_profile([stray_fits(c, corner_grid(c.intensity, CHECKERBOARD_A1)) for c in captures])
    assert abs(estimate.share - share) < 0.005
    assert abs(estimate.share - share) < 2 * estimate.share_sd < 0.01
    assert 8.5 < estimate.halo_sigma_px < 12.0
