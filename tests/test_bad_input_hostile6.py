"""Hostile session 6's bad inputs: one line naming the file and field, exit 2, never a traceback or a
silently wrong result (JSON that is not UTF-8 or nested too deeply, ...)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cellctl.cli import main


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    """cellctl's exit code and its stderr's last line (the error a user reads)."""
    code = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    return code, err[-1] if err else ""


@pytest.fixture
def capture(tmp_path: Path, fixtures_dir: Path) -> Path:
    folder = tmp_path / "cap"
    shutil.copytree(fixtures_dir / "capture_planar", folder)
    return folder


def test_a_utf16_or_deeply_nested_json_file_is_one_line(capsys, capture):
    # PowerShell 5's Out-File writes UTF-16LE with a BOM: was a UnicodeDecodeError traceback
    camera = capture / "camera.json"
    text = camera.read_text()
    camera.write_bytes(b"\xff\xfe" + text.encode("utf-16-le"))
    code, line = run_cli(capsys, "extract", str(capture))
    assert code == 2 and line == f"cellctl extract: {camera}: not UTF-8 text (a UTF-16 file: save it as UTF-8)"
    camera.write_bytes(text.encode("utf-8").replace(b'"fx"', b'"f\xe9x"'))  # Latin-1 bytes
    code, line = run_cli(capsys, "extract", str(capture))
    assert code == 2 and line.startswith(f"cellctl extract: {camera}: not UTF-8 text (byte ")
    camera.write_text("[" * 100_000 + "]" * 100_000)  # was a RecursionError traceback
    code, line = run_cli(capsys, "extract", str(capture))
    assert (
        code == 2 and line == f"cellctl extract: {camera}: JSON nested too deeply (arrays or objects within each other)"
    )
    camera.write_text(text)  # as it was: read as before
    assert json.loads(camera.read_text())["width"] == 640
    assert run_cli(capsys, "extract", str(capture), "--pitch", "0.05")[0] == 0


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("psf_sigma_px", 50, "field 'psf_sigma_px' must be 0 to 1.5 px (the lens core's blur"),  # was 4 cm off
        ("psf_sigma_px", 2.0, "field 'psf_sigma_px' must be 0 to 1.5 px"),  # was 2.5 cm off
        ("halo_sigma_px", 1.0, "field 'halo_sigma_px' must be 2 to 800 px (2 px to the image's diagonal), got 1"),
        ("halo_sigma_px", 5000, "field 'halo_sigma_px' must be 2 to 800 px"),
        ("modulation_hz", 1e12, "field 'modulation_hz' must be 1e+06 to 5e+08 Hz (1 to 500 MHz"),
        ("modulation_hz", 1e3, "field 'modulation_hz' must be 1e+06 to 5e+08 Hz"),
        ("unambiguous_range_m", 0.01, "field 'unambiguous_range_m' must be 0.1 to 1000 m"),
    ],
)
def test_camera_optics_no_tof_camera_has_are_refused(capsys, capture, key, value, expected):
    camera = capture / "camera.json"
    data = json.loads(camera.read_text())
    data.update({"psf_sigma_px": 0.5, "halo_sigma_px": 20.0, "modulation_hz": 25e6, "stray_share": 0.02})
    camera.write_text(json.dumps(data))
    assert run_cli(capsys, "extract", str(capture), "--pitch", "0.05", "--bar-diameter", "0.004")[0] == 0
    data[key] = value
    camera.write_text(json.dumps(data))
    code, line = run_cli(capsys, "extract", str(capture), "--pitch", "0.05", "--bar-diameter", "0.004")
    assert code == 2 and line.startswith(f"cellctl extract: {camera}: {expected}"), line


def test_a_range_shorter_than_the_depths_is_refused(capsys, capture):
    # capture_planar's depths reach 2.71 m (its wall): a 0.1-0.5 m range contradicts depth.png (0.1: was 60 of 154
    # points, exit 0)
    camera = capture / "camera.json"
    data = json.loads(camera.read_text())
    data["unambiguous_range_m"] = 0.5
    camera.write_text(json.dumps(data))
    code, line = run_cli(capsys, "extract", str(capture), "--pitch", "0.05")
    assert code == 2
    assert line.startswith(
        f"cellctl extract: {camera}: field 'unambiguous_range_m' is 0.5 m but depth.png holds depths to "
    )
    data["unambiguous_range_m"] = 2.75  # a range that holds them
    camera.write_text(json.dumps(data))
    assert run_cli(capsys, "extract", str(capture), "--pitch", "0.05")[0] == 0


def test_a_session_whose_poses_are_in_metres_is_refused(capsys, tmp_path, fixtures_dir):
    # pos_mm / 1000: calibrate refused it, reconstruct fused 4 views at the base origin into 242 points and a
    # Poisson surface of 0.57 m2 (exit 0)
    session = tmp_path / "session"
    shutil.copytree(fixtures_dir / "session_small", session)
    poses = sorted((session / "captures" / "scan").glob("*/pose.json"))
    assert len(poses) == 4
    for path in poses:
        data = json.loads(path.read_text())
        data["tcp"]["pos_mm"] = [v / 1000 for v in data["tcp"]["pos_mm"]]
        path.write_text(json.dumps(data))
    code, line = run_cli(capsys, "reconstruct", str(session))
    assert code == 2
    assert line.startswith(f"cellctl reconstruct: {poses[-1]}: every tcp pos_mm of step scan is within ")
    assert line.endswith(
        " mm of the robot's base origin, where no flange can be: pos_mm must be millimetres (it looks like metres)"
    )


def _png_header(width: int, height: int) -> bytes:
    """A PNG's signature and IHDR chunk (16-bit grey) with no image data: what the size check reads."""
    import zlib

    body = b"IHDR" + width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([16, 0, 0, 0, 0])
    return b"\x89PNG\r\n\x1a\n" + (13).to_bytes(4, "big") + body + zlib.crc32(body).to_bytes(4, "big")


def test_an_image_is_sized_from_its_header_before_it_is_decoded(capsys, capture):
    # a 0.5 MB depth.png of 16000 x 16000 zeros decoded to 1 GB in 29 s before the size check refused it
    from cellctl.errors import FormatError
    from cellctl.formats import read_image

    (capture / "depth.png").write_bytes(_png_header(16000, 16000))  # no data to decode: refused from the header
    code, line = run_cli(capsys, "extract", str(capture))
    assert (
        code == 2
        and line == f"cellctl extract: {capture / 'depth.png'}: image is 16000x16000 but camera.json says 640x480"
    )
    (capture / "big.png").write_bytes(_png_header(9000, 9000))
    with pytest.raises(FormatError, match=r"big.png: image is 9000x9000, over 64,000,000 pixels \(calibration image\)"):
        read_image(capture / "big.png", "calibration image")


def test_a_pitch_the_views_do_not_show_is_refused(capsys, tmp_path, fixtures_dir):
    # session_small's mesh is 0.08 m: --pitch 0.5 fused 8 stray points into a 0.36 m2 surface (0.517), exit 0
    session = tmp_path / "session"
    shutil.copytree(fixtures_dir / "session_small", session)
    code, line = run_cli(capsys, "reconstruct", str(session), "--pitch", "0.5")
    assert code == 2
    assert line.startswith(
        f"cellctl reconstruct: {session / 'captures' / 'scan'}: the mesh pitch given, 0.5 m (--pitch or the "
        "config's mesh.pitch_m), is not the pitch the views show: 0.079"
    )
    assert run_cli(capsys, "reconstruct", str(session), "--pitch", "0.085", "--json", str(tmp_path / "r.json"))[0] == 0
    assert len(json.loads((tmp_path / "r.json").read_text())["grid_points_m"]) == 99  # within 10 %: as before


def test_optics_on_a_board_too_far_away_is_one_line(capsys, tmp_path):
    # a board at 3 m: stray_share 1.46 +- 4.12 was written (rc 0), which camera.json's reader refuses
    from cellctl.calibration.optics import measure_optics
    from cellctl.formats import write_capture, write_json
    from drivers.sim.optics import helios_camera_model
    from drivers.sim.render import render_capture
    from drivers.sim.scenes import CHECKERBOARD_A1, scene_by_name

    scene = scene_by_name("checkerboard", background_m=1.0)
    rng = np.random.default_rng(1)
    near, far = (
        render_capture(scene, helios_camera_model(), scene.camera_pose(d, 0.0), name, frames=2, rng=rng)[0]
        for d, name in ((1.0, "near"), (3.0, "far"))
    )
    estimate = measure_optics([far, near], CHECKERBOARD_A1)  # the far one left out, the near one measures
    assert [record.name for record in estimate.captures] == ["near"]
    assert 0 <= estimate.stray_share < 0.1 and abs(estimate.captures[0].distance_m - 1.0) < 0.05
    write_capture(tmp_path / "far", far)
    write_json(tmp_path / "target.json", {"kind": "checkerboard", "inner_corners": [11, 8], "square_m": 0.065})
    code, line = run_cli(capsys, "optics", str(tmp_path / "far"), "--json", str(tmp_path / "o.json"))
    assert code == 2 and not (tmp_path / "o.json").exists()
    assert line.startswith("cellctl optics: far: the board is 3.0") and line.endswith(
        " m away, outside the 0.3-2.5 m the optics measurement holds for"
    )
    write_capture(tmp_path / "near", near)  # with a board in range: the far one left out, counted out
    assert main(["optics", str(tmp_path / "far"), str(tmp_path / "near"), "--json", str(tmp_path / "o.json")]) == 0
    err = capsys.readouterr().err
    assert "far: the board is 3.0" in err and "in a halo of" in err and "px (1 captures)" in err
    assert 0 <= json.loads((tmp_path / "o.json").read_text())["stray_share"] < 0.1


def test_optics_refuses_a_capture_copied_under_another_name(capsys, tmp_path, fixtures_dir):
    # one capture copied under four names counted four times: every sd halved, rc 0
    source = fixtures_dir / "checkerboard_captures"
    shutil.copy(source / "target.json", tmp_path / "target.json")
    for name in ("c1", "c2", "c3"):
        shutil.copytree(source / ("01" if name == "c2" else "00"), tmp_path / name)
    folders = [str(tmp_path / name) for name in ("c1", "c2", "c3")]
    code, line = run_cli(capsys, "optics", *folders, "--json", str(tmp_path / "o.json"))
    assert code == 2 and not (tmp_path / "o.json").exists()
    assert line == (
        f"cellctl optics: {tmp_path / 'c3' / 'depth.png'}: the same bytes as {tmp_path / 'c1' / 'depth.png'} "
        "(a copied capture would count twice): give each capture once"
    )
