"""Bad input gets one clear line naming the file or field and what was expected, and exit code 2; never a
traceback, a silently wrong result, an unbounded allocation or a deleted folder (issue 15)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cellctl.cli import main
from cellctl.errors import FormatError
from cellctl.formats import Surface, read_surface, write_surface


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    """cellctl's exit code and its stderr's last line (the error a user reads)."""
    code = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    return code, err[-1] if err else ""


def edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


# ---------------------------------------------------------------- captures and camera.json


@pytest.fixture
def capture(tmp_path, fixtures_dir) -> Path:
    folder = tmp_path / "cap"
    shutil.copytree(fixtures_dir / "capture_planar", folder)
    return folder


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("fx", 1e20, "field 'fx' must be 64 to 1e+06 px for an image 640 px across (a field of view under 157 deg"),
        ("fy", 1.0, "field 'fy' must be 48 to 1e+06 px"),
        ("cx", 5000, "field 'cx' must lie on the image (0 to 640 px: the principal point), got 5000"),
        ("cy", -3, "field 'cy' must lie on the image (0 to 480 px"),
        ("depth_scale", 1e-9, "field 'depth_scale' must be 1 to 1e6 counts per metre"),
    ],
)
def test_extract_refuses_intrinsics_no_lens_has(capsys, capture, key, value, expected):
    # fx = 1e20 was a traceback deep in OpenCV; cx = 5000 shifted every point by metres without a word
    edit_json(capture / "camera.json", lambda data: data.update({key: value}))
    code, line = run_cli(capsys, "extract", str(capture))
    assert code == 2
    assert line.startswith(f"cellctl extract: {capture / 'camera.json'}: ") and expected in line


def test_an_image_larger_than_any_camera_gives_is_refused_before_reading_it(capture):
    edit_json(capture / "camera.json", lambda data: data.update(width=100_000, height=100_000))
    with pytest.raises(FormatError, match="image size must be 1 to 16384 pixels a side, got 100000x100000"):
        from cellctl.formats import read_capture

        read_capture(capture)


# ---------------------------------------------------------------- calibration datasets


def test_calibrate_refuses_a_robot_position_outside_any_cell(capsys, tmp_path, fixtures_dir):
    dataset = tmp_path / "calib"
    shutil.copytree(fixtures_dir / "calib_eye_in_hand", dataset)
    edit_json(dataset / "poses.json", lambda data: data["poses"][0]["tcp"]["pos_mm"].__setitem__(0, 1e300))
    code, line = run_cli(capsys, "calibrate", str(dataset))
    assert code == 2
    assert line.startswith(f"cellctl calibrate: {dataset / 'poses.json'}: field 'poses[0].tcp.pos_mm' must lie")
    assert "within 20000 mm of the robot base" in line


# ---------------------------------------------------------------- surfaces


def ply_header(vertices: int, faces: int, fmt: str = "binary_little_endian") -> bytes:
    return (
        f"ply\nformat {fmt} 1.0\nelement vertex {vertices}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {faces}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()


def test_a_ply_header_claiming_two_billion_vertices_is_refused_before_allocating(capsys, tmp_path):
    # was MemoryError (std::bad_alloc) from Open3D
    path = tmp_path / "huge.ply"
    path.write_bytes(ply_header(2_000_000_000, 1) + bytes(12))
    code, line = run_cli(capsys, "plan", "spray", "--surface", str(path))
    assert code == 2
    assert line == (
        f"cellctl plan: {path}: the PLY header claims 2000000000 vertex elements; a cell's surface has at most 5000000"
    )


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_a_ply_header_claiming_more_than_the_file_holds_is_refused(tmp_path, fmt):
    path = tmp_path / "short.ply"
    path.write_bytes(ply_header(1_000_000, 2, fmt) + bytes(100))
    # three floats a vertex and a list's count a face (binary), two characters a property (ASCII)
    least = 1_000_000 * 12 + 2 * 1 if fmt != "ascii" else 1_000_000 * 6 + 2 * 2
    with pytest.raises(FormatError) as error:
        read_surface(path)
    message = f"claims 1000000 vertex, 2 face, which need at least {least} bytes, but the file holds 101"
    assert message in str(error.value)


def test_a_surface_in_millimetres_is_refused_not_planned_over_terabytes(capsys, tmp_path, fixtures_dir):
    surface = read_surface(fixtures_dir / "surface_small.ply")
    path = write_surface(tmp_path / "mm.ply", Surface(surface.vertices * 1000, surface.triangles, surface.normals))
    code, line = run_cli(capsys, "plan", "spray", "--surface", str(path))
    assert code == 2
    assert line.startswith(f"cellctl plan: {path}: the surface must lie in the cell, robot base frame in metres")
    assert "(millimetres? scale it by 0.001)" in line


def test_a_surface_within_the_cell_still_reads(tmp_path):
    vertices = np.array([[0.5, -9, 0], [1.5, -9, 0], [1.5, 9, 2], [0.5, 9, 2]], float)
    path = write_surface(tmp_path / "s.ply", Surface(vertices, np.array([[0, 1, 2], [0, 2, 3]])))
    assert read_surface(path).area_m2 == pytest.approx(np.hypot(18, 2) * 1.0)


# ---------------------------------------------------------------- sim render


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--seed", "-1"], "cellctl sim: --seed must be an integer from 0 to 4294967295, got -1"),
        (["--out", "/proc/x/y"], "cellctl sim: --out /proc/x/y: cannot write the capture (No such file or directory)"),
    ],
)
def test_sim_render_bad_seed_or_unwritable_out_is_one_line(capsys, tmp_path, args, expected):
    argv = ["sim", "render", "--scene", "mesh_planar", "--out", str(tmp_path / "c"), *args]
    code, line = run_cli(capsys, *argv)
    assert (code, line) == (2, expected)


def test_sim_render_never_deletes_a_folder_it_did_not_write(capsys, tmp_path):
    # it used to replace DIR whatever it held, a folder of the user's files included
    folder = tmp_path / "thesis"
    folder.mkdir()
    (folder / "chapter1.tex").write_text("three years of work")
    code, line = run_cli(capsys, "sim", "render", "--scene", "mesh_planar", "--out", str(folder))
    assert code == 2
    assert (
        line
        == f"cellctl sim: {folder}: exists and holds what this did not write (chapter1.tex); name a new or empty folder"
    )
    assert (folder / "chapter1.tex").read_text() == "three years of work"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]  # no truth, staging or trash left
    only_camera = tmp_path / "notes"  # capture-like names but not a whole capture: still the user's
    only_camera.mkdir()
    (only_camera / "camera.json").write_text("{}")
    assert run_cli(capsys, "sim", "render", "--scene", "mesh_planar", "--out", str(only_camera))[0] == 2
    assert (only_camera / "camera.json").read_text() == "{}"


def test_sim_render_replaces_its_own_earlier_capture(capsys, tmp_path):
    out = tmp_path / "cap"
    assert main(["sim", "render", "--scene", "mesh_planar", "--out", str(out), "--seed", "1"]) == 0
    first = (out / "depth.png").read_bytes()
    assert main(["sim", "render", "--scene", "mesh_planar", "--out", str(out), "--seed", "2"]) == 0
    assert (out / "depth.png").read_bytes() != first  # another noise draw: the capture was replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap", "cap.truth.json"]
    capsys.readouterr()


# ---------------------------------------------------------------- sessions: replay and reconstruct


def interrupted_record() -> dict:
    """session.json as SessionStore.recover leaves a session its daemon died in: coarse scan done, no more."""
    return {
        "id": "0003-20261218-080000-scan",
        "number": 3,
        "status": "interrupted",
        "reason": "the daemon stopped while this session was running; its data is kept as it was",
        "recipe": {"number": 1, "name": "scan", "steps": [{"name": n} for n in ("coarse_scan", "refined_scan")]},
        "steps": [{"index": 1, "name": "coarse_scan", "status": "done"}, {"index": 2, "name": "refined_scan"}],
        "results": {"area_m2": 0.256},
    }


def test_replay_of_an_interrupted_session_says_it_is_partial(capsys, tmp_path, fixtures_dir):
    # it reported the area as if the session had finished
    session = tmp_path / "0003"
    shutil.copytree(fixtures_dir / "session_small", session)
    (session / "session.json").write_text(json.dumps(interrupted_record()))
    assert main(["replay", str(session)]) == 0
    out, err = capsys.readouterr()
    assert [line for line in err.splitlines() if "PARTIAL" in line] == [
        "cellctl replay: PARTIAL: the session was interrupted (the daemon stopped while this session was running; "
        "its data is kept as it was); steps not finished: refined_scan; the results are of what it recorded, "
        "not a whole session's"
    ]
    shown = json.loads(out)
    assert (shown["session_status"], shown["complete"], shown["unfinished_steps"]) == (
        "interrupted",
        False,
        ["refined_scan"],
    )
    written = json.loads((session / "replay" / "replay.json").read_text())
    assert (written["session_status"], written["complete"]) == ("interrupted", False)
    assert written["note"].startswith("PARTIAL: the session was interrupted")


@pytest.mark.parametrize("command", ["reconstruct", "replay"])
def test_a_corrupt_session_record_is_named_not_taken_for_a_missing_config(capsys, tmp_path, fixtures_dir, command):
    # reconstruct said "no config snapshot" and went on with the default cell's
    session = tmp_path / "0004"
    shutil.copytree(fixtures_dir / "session_small", session)
    (session / "session.json").write_text('{"status": "compl')
    code, line = run_cli(capsys, command, str(session))
    assert code == 2
    assert line.startswith(f"cellctl {command}: {session / 'session.json'}: not valid JSON")
    assert line.endswith(
        "the session record is corrupt, so the config it ran with is unknown "
        "(repair it, or move it away to use the default cell config)"
    )
    assert not (session / "replay").exists()


# ---------------------------------------------------------------- the cell config


def config_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    return path


def test_a_binary_file_as_config_is_one_line(capsys, tmp_path):
    # was a UnicodeDecodeError traceback
    path = tmp_path / "cell.yaml"
    path.write_bytes(bytes([0x8E, 0xFF, 0x00, 0x13]) * 64)
    code, line = run_cli(capsys, "plan", "coarse", "--config", str(path))
    assert (code, line) == (2, f"cellctl plan: {path}: not a YAML text file (byte 0 is not UTF-8)")


def test_set_naming_a_camera_the_cell_has_not_is_one_line(capsys):
    # was an IndexError traceback
    code, line = run_cli(capsys, "plan", "coarse", "--set", "cameras.5.name=x")
    assert (code, line) == (2, "cellctl plan: --set cameras.5.name: cameras has 1 entry (0 to 0), not 5")


@pytest.mark.parametrize(
    ("setting", "expected"),
    [
        # accepted before, then failed deep inside (a negative noise sigma) or meant nothing real
        ("sim.robot_noise_mm=-1", "sim.robot_noise_mm must be between 0 and 5 mm, got -1.0"),
        ("plc.heartbeat_timeout_s=1e308", "plc.heartbeat_timeout_s must be between 0.2 and 60 s, got 1e+308"),
        ("plc.heartbeat_timeout_s=1e-9", "plc.heartbeat_timeout_s must be between 0.2 and 60 s, got 1e-09"),
        (
            "plc.allowed_clients=[not-an-ip]",
            "plc.allowed_clients[0] must be an IP address or a CIDR network (e.g. 192.168.10.20 or 192.168.10.0/24), "
            "got 'not-an-ip'",
        ),
        (
            "robot.home_joints_deg=[720, 0, 0, 0, 30, 0]",
            "robot.home_joints_deg must be within the IRB 4600's joint limits (joint 1: -180 to 180 deg), "
            "got [720, 0, 0, 0, 30, 0]",
        ),
        ("spray.footprint_sigma_m=1e-9", "spray.footprint_sigma_m must be between 0.01 and 0.5 m, got 1e-09"),
        ("sim.seed=-1", "sim.seed must be between 0 and 4.29497e+09, got -1"),
        ("robot.speed_mm_s=1e9", "robot.speed_mm_s must be > 0 and <= 7000 mm/s, got 1000000000.0"),
        ("obstacles.0.center_m=[1e6, 0, 0]", "obstacles[0].center_m[0] must be between -20 and 20 m, got 1000000.0"),
    ],
)
def test_values_no_real_cell_has_are_refused_naming_the_field(capsys, setting, expected):
    code, line = run_cli(capsys, "plan", "coarse", "--set", setting)
    assert code == 2
    assert line.startswith(f"cellctl plan: --set {setting} (in ") and line.endswith(f"): {expected}")


def test_allowed_clients_take_addresses_and_cidr_networks(tmp_path):
    from cellctl.config import load_config

    config = load_config(config_file(tmp_path, "plc: {allowed_clients: [127.0.0.0/8, 10.1.2.3, 'fd00::/8']}"))
    assert config.plc.allowed_clients == ("127.0.0.0/8", "10.1.2.3", "fd00::/8")


def test_every_default_lies_within_its_own_bounds():
    import dataclasses

    from cellctl.config import CellConfig, build

    defaults = dataclasses.asdict(CellConfig())
    defaults["cameras"] = [dataclasses.asdict(camera) for camera in CellConfig().cameras]
    assert build(CellConfig, defaults, "defaults", "") == CellConfig()


# ---------------------------------------------------------------- files a config names (the README install path)


def test_a_cell_yaml_copied_alone_finds_the_shipped_pose_sets(tmp_path):
    # README: copy cell.yaml to /etc/cellctl; its relative scan.coarse_poses was missing at the first Start
    from cellctl.config import DEFAULT_CONFIG, SHIPPED_CONFIG_DIR, load_config

    etc = tmp_path / "etc-cellctl"
    etc.mkdir()
    shutil.copy(DEFAULT_CONFIG, etc / "cell.yaml")
    config = load_config(etc / "cell.yaml")
    assert config.resolve(config.scan.coarse_poses) == SHIPPED_CONFIG_DIR / "poses" / "coarse.yaml"
    (etc / "poses").mkdir()  # a pose set beside the config wins over the shipped one
    shutil.copy(SHIPPED_CONFIG_DIR / "poses" / "coarse.yaml", etc / "poses" / "coarse.yaml")
    assert load_config(etc / "cell.yaml").resolve(config.scan.coarse_poses) == etc / "poses" / "coarse.yaml"


def test_a_pose_set_the_config_names_is_checked_when_it_is_loaded(capsys, tmp_path):
    from cellctl.config import SHIPPED_CONFIG_DIR

    path = config_file(tmp_path, "scan: {coarse_poses: poses/nosuch.yaml}")
    code, line = run_cli(capsys, "run", "--config", str(path))  # before anything serves
    assert (code, line) == (
        2,
        f"cellctl run: {path}: scan.coarse_poses: no pose set {tmp_path / 'poses' / 'nosuch.yaml'} "
        f"nor shipped with cellctl ({SHIPPED_CONFIG_DIR / 'poses' / 'nosuch.yaml'})",
    )
    (tmp_path / "broken.yaml").write_text("poses: []\n")
    path = config_file(tmp_path, "scan: {coarse_poses: broken.yaml}")
    code, line = run_cli(capsys, "run", "--config", str(path))
    assert (code, line) == (
        2,
        f"cellctl run: {path}: scan.coarse_poses: {tmp_path / 'broken.yaml'}: field 'poses' is empty",
    )


def test_the_pose_sets_and_recipes_ship_inside_the_package():
    """pyproject's package-data takes *.yaml from every package folder; cellctl/shipped holds config/ and
    sequences/ (links in a checkout, copies in a wheel), so an installed cellctl has them."""
    import tomllib

    import cellctl
    from cellctl.config import PROJECT_DIR

    shipped = Path(cellctl.__file__).parent / "shipped"
    for name in ("config/cell.yaml", "config/example-real-cell.yaml", "config/poses/coarse.yaml"):
        assert (shipped / name).is_file(), name
    assert sorted(p.name for p in (shipped / "sequences").glob("*.yaml")) == sorted(
        p.name for p in (PROJECT_DIR / "sequences").glob("*.yaml")
    )
    project = tomllib.loads((PROJECT_DIR / "pyproject.toml").read_text())
    assert "*.yaml" in project["tool"]["setuptools"]["package-data"]["*"]
    assert "cellctl*" in project["tool"]["setuptools"]["packages"]["find"]["include"]


def test_a_sessions_dir_that_cannot_be_written_is_a_config_error_at_start():
    # /proc/self exists and is a folder nothing can be written in (as a read-only mount, root too): the
    # daemon's start (service.run and build_daemon call this before serving) went on and failed later
    # with a traceback from the session store
    from cellctl.cell.service import make_sessions_dir
    from cellctl.errors import ConfigError

    with pytest.raises(ConfigError, match=r"^sessions.dir: cannot write in /proc/self: "):
        make_sessions_dir("/proc/self")


@pytest.mark.parametrize("mode", [["--no-refine"], ["--fixed-intrinsics"]])
def test_calibrate_refuses_a_camera_a_metre_off_the_flange_from_a_square_ten_times_too_small(
    capsys, tmp_path, fixtures_dir, mode
):
    # it returned camera_in_tcp 1.1 m off the flange without a word (the board's scale is the only length
    # the images give; a wrong square_m scales the camera's offset)
    dataset = tmp_path / "calib"
    shutil.copytree(fixtures_dir / "calib_eye_in_hand", dataset)
    edit_json(dataset / "target.json", lambda data: data.update(square_m=0.0065))
    out = tmp_path / "result.json"
    code, line = run_cli(capsys, "calibrate", str(dataset), *mode, "--json", str(out))
    assert code == 2
    if mode == ["--fixed-intrinsics"]:  # refined: the robot's translations give the board's size (hostile6 F5)
        prefix = f"cellctl calibrate: {dataset / 'target.json'}: square_m 0.0065 m disagrees with the robot's "
        assert line.startswith(prefix), line
        assert 0.06 < float(line.split("features ")[1].split(" m apart")[0]) < 0.07, line
    else:
        prefix = f"cellctl calibrate: {dataset}: the calibration puts the camera "
        assert line.startswith(prefix)
        # ten times the true 0.1-0.13 m (the scale is the board's), as far as the scaled-up noise lets it land
        assert 0.9 < float(line[len(prefix) :].split(" ", 1)[0]) < 1.4
        assert line.endswith(
            " m from the flange (camera_in_tcp), more than --max-offset 0.5 m: check target.json's size (0.0065 m) "
            "against the printed board and that poses.json's pos_mm are millimetres; nothing written"
        )
    assert not out.exists()
    # the true square: the camera sits 0.15 m off the flange, and the result is written
    edit_json(dataset / "target.json", lambda data: data.update(square_m=0.065))
    assert main(["calibrate", str(dataset), *mode, "--json", str(out)]) == 0
    assert 0.1 < np.linalg.norm(np.asarray(json.loads(out.read_text())["camera_in_tcp"])[:3, 3]) < 0.2


def test_a_cidr_allow_list_lets_in_the_clients_of_its_network_and_no_other():
    # 127.0.0.0/8 was accepted by the config and then matched as a string: every client was refused
    from pymodbus.client import ModbusTcpClient
    from pymodbus.exceptions import ModbusException

    from drivers.plc import registers
    from drivers.plc.server import ModbusPlcServer
    from drivers.plc.tcp import allowed

    with ModbusPlcServer("tcp", host="127.0.0.1", port=0, allowed_clients=("127.0.0.0/8",)) as plc:
        plc.publish({registers.STATE: 2})
        client = ModbusTcpClient("127.0.0.1", port=plc.address[1], timeout=2)
        client.connect()
        assert client.read_input_registers(0, count=1, device_id=1).registers == [2]
        client.close()
    with ModbusPlcServer("tcp", host="127.0.0.1", port=0, allowed_clients=("192.0.2.0/24",)) as plc:
        client = ModbusTcpClient("127.0.0.1", port=plc.address[1], timeout=0.5, retries=0)
        client.connect()
        with pytest.raises((ModbusException, ConnectionError)):  # the server closes the connection
            client.read_input_registers(0, count=1, device_id=1)
        client.close()
    import ipaddress

    networks = [ipaddress.ip_network("10.0.0.0/24"), ipaddress.ip_network("fd00::/8")]
    assert [allowed(h, networks) for h in ("10.0.0.7", "::ffff:10.0.0.7", "fd00::1", "10.0.1.7", "?")] == [
        True,
        True,
        True,
        False,
        False,
    ]


def test_a_set_naming_a_missing_pose_set_is_blamed(tmp_path):
    from cellctl.config import DEFAULT_CONFIG, load_config
    from cellctl.errors import ConfigError

    missing = tmp_path / "coarse.yaml"
    with pytest.raises(ConfigError) as error:
        load_config(DEFAULT_CONFIG, ["plc.port=1502", f"scan.coarse_poses={missing}"])
    assert (
        str(error.value)
        == f"--set scan.coarse_poses={missing} (in {DEFAULT_CONFIG}): scan.coarse_poses: no pose set {missing}"
    )


def test_calibrate_with_a_square_ten_times_too_small_is_one_line_in_the_default_mode_too(
    capsys, tmp_path, fixtures_dir
):
    # the default refinement (intrinsics refined) met a singular normal matrix: a numpy LinAlgError traceback
    dataset = tmp_path / "calib"
    shutil.copytree(fixtures_dir / "calib_eye_in_hand", dataset)
    edit_json(dataset / "target.json", lambda data: data.update(square_m=0.0065))
    out = tmp_path / "result.json"
    code, line = run_cli(capsys, "calibrate", str(dataset), "--json", str(out))
    assert code == 2
    assert line.startswith(f"cellctl calibrate: {dataset}: ")
    assert "target.json" in line
    assert not out.exists()


# ---------------------------------------------------------------- recorded joints (review6 R0, R13)


def test_calibrate_names_the_poses_entry_whose_recorded_joints_disagree_with_its_tcp(capsys, tmp_path, fixtures_dir):
    from cellctl import kinematics
    from cellctl.formats import read_calibration_dataset

    dataset = tmp_path / "calib"
    shutil.copytree(fixtures_dir / "real_eye_in_hand_circlegrid", dataset)
    views = read_calibration_dataset(dataset).views
    elsewhere = kinematics.ik_nearest(views[4].tcp_in_base, kinematics.READY_JOINTS_RAD)  # poses[4]'s joints
    moved = np.linalg.norm(kinematics.fk(elsewhere)[:3, 3] - views[5].tcp_in_base[:3, 3]) * 1000
    edit_json(
        dataset / "poses.json", lambda data: data["poses"][5].__setitem__("joints_deg", np.degrees(elsewhere).tolist())
    )
    code, line = run_cli(capsys, "calibrate", str(dataset), "--robot-model", "irb4600")
    assert code == 2
    assert line.startswith(
        f"cellctl calibrate: {dataset}: robot model irb4600: poses.json field 'poses[5].joints_deg' "
        f"({views[5].image}): the joints put the flange {moved:.1f} mm / "
    )
    assert "usually a tool frame active when recording: the tcp must be the flange, tool0" in line


def test_calibrate_names_the_poses_entry_outside_the_arms_reach(capsys, tmp_path, fixtures_dir):
    dataset = tmp_path / "calib"
    shutil.copytree(fixtures_dir / "real_eye_in_hand_circlegrid", dataset)
    edit_json(dataset / "poses.json", lambda data: data["poses"][3]["tcp"].__setitem__("pos_mm", [4000.0, 0.0, 500.0]))
    code, line = run_cli(capsys, "calibrate", str(dataset), "--robot-model", "irb4600")
    assert code == 2
    image = json.loads((dataset / "poses.json").read_text())["poses"][3]["image"]
    assert line == (
        f"cellctl calibrate: {dataset}: robot model irb4600: poses.json field 'poses[3].tcp' ({image}): "
        "the reported flange pose is outside the IRB 4600's reach"
    )


# ---------------------------------------------------------------- bar diameter (hostile6 F13)


@pytest.mark.parametrize("diameter", ["0.0016", "0.008"])
def test_extract_refuses_a_bar_diameter_the_bars_do_not_measure(capsys, fixtures_dir, diameter):
    # capture_planar's bars are 4 mm (truth/capture_planar.json); 8 mm moved every point +24 mm, exit 0
    capture = fixtures_dir / "capture_planar"
    code, line = run_cli(capsys, "extract", str(capture), "--pitch", "0.05", "--bar-diameter", diameter)
    assert code == 2
    assert line.startswith(
        f"cellctl extract: {capture}: bar diameter {float(diameter) * 1000:.1f} mm (--bar-diameter / "
        "mesh.bar_diameter_m) but the bars measure 5.1 mm wide (median of "
    )
    assert line.endswith("check the diameter (a radius, or a nominal size?)")


def test_extract_takes_the_true_bar_diameter(capsys, fixtures_dir, tmp_path):
    out = tmp_path / "points.json"
    args = ("extract", str(fixtures_dir / "capture_planar"), "--pitch", "0.05", "--bar-diameter", "0.004")
    assert run_cli(capsys, *args, "--json", str(out))[0] == 0
    assert len(json.loads(out.read_text())["capture_planar"]) == 154
