"""`cellctl capture` against the Helios twin: one capture folder as the scan step writes it.

Each case runs in its own network namespace (drivers/camera/netns.py) with a first-generation Helios
twin (the paper's camera) on 127.0.0.2 before a wall 2.4 m away, so no other twin on the machine can
answer in its place; the command runs as a user runs it, and its exit code and stderr are checked.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from cellctl.formats import read_capture
from drivers.camera.netns import in_loopback_namespace, namespaces_available

pytestmark = pytest.mark.skipif(not namespaces_available(), reason="no user + network namespaces (unshare -rn)")

CHILD = """
import sys
from cellctl.cli import main
from drivers.camera.twin import TwinProcess, TwinSpec
spec = TwinSpec(address="127.0.0.2", serial="HLS-CAPT-0001", model="HLS003S", source="plane:2.4", seed=5)
with TwinProcess(spec):
    code = main(sys.argv[1:])
sys.exit(code)
"""


def _capture(out, *extra: str) -> subprocess.CompletedProcess[str]:
    sets = ["cameras.0.driver=aravis", "cameras.0.address=127.0.0.2", "cameras.0.frames_averaged=2", *extra]
    argv = ["capture", "--out", str(out), "--frames", "2"]
    for item in sets:
        argv += ["--set", item]
    command = in_loopback_namespace([sys.executable, "-c", CHILD, *argv], ["127.0.0.2"])
    return subprocess.run(command, capture_output=True, text=True, timeout=240, check=False)


def test_capture_writes_the_folder_with_the_mode_chosen_for_the_backdrop(tmp_path):
    done = _capture(tmp_path / "c001", "cameras.0.backdrop_m=2.6", "cameras.0.stray_share=0.03")
    assert done.returncode == 0, done.stderr[-2000:]
    capture = read_capture(tmp_path / "c001")
    # backdrop 2.6 m + 0.5 m margin: beyond the near mode's 1.5 m, so the far one
    assert capture.camera.operating_mode == "Distance6000mm" and capture.camera.frames_averaged == 4
    assert float(np.nanmedian(capture.depth_m[200:280, 280:360])) == pytest.approx(2.4, abs=0.01)
    written = json.loads((tmp_path / "c001" / "camera.json").read_text())
    assert written["device"]["model"] == "HLS003S-001" and written["unambiguous_range_m"] > 5.9
    assert written["stray_share"] == 0.03 and written["exposure_us"] == 1000.0  # the config's
    assert isinstance(written["temperature_c"], float) and "Distance6000mm" in done.stderr


def test_a_mode_or_filter_the_device_lacks_is_one_line_and_exit_2(tmp_path):
    done = _capture(tmp_path / "c002", "cameras.0.operating_mode=Distance3000mmSingleFreq")
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and not (tmp_path / "c002").exists()
    assert lines[-1].startswith("cellctl capture: camera cam0 (at 127.0.0.2): Scan3dOperatingMode has no entry")
    assert "the device has Distance1500mm, Distance6000mm" in lines[-1] and "Traceback" not in done.stderr
    done = _capture(tmp_path / "c003", "cameras.0.flying_pixels=true")
    assert done.returncode == 2 and "has no feature Scan3dFlyingPixelsRemovalEnable" in done.stderr.splitlines()[-1]


def test_the_default_configs_sim_camera_without_an_address_is_one_line_naming_the_twin(tmp_path, capsys):
    from cellctl.cli import main

    assert main(["capture", "--out", str(tmp_path / "c003")]) == 2  # config/cell.yaml: cam0, driver sim
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "cellctl capture: camera cam0: driver sim with no address: capture opens a Helios over GigE Vision; "
        "start the twin (cellctl sim camera) and name it (--set cameras.0.address=127.0.0.1)"
    ]
    assert not (tmp_path / "c003").exists()
