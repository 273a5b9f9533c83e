"""The session recording: what the recorder logs is in recording.rrd, read back from the file."""

from __future__ import annotations

import subprocess
from collections import defaultdict

import numpy as np

from bench.processes import free_port
from cellctl.cell.rerun_log import Recorder
from cellctl.config import PROJECT_DIR
from cellctl.formats import CameraModel
from cellctl.geometry import look_at

RERUN = PROJECT_DIR / ".venv" / "bin" / "rerun"


def read_back(path):
    """entity path -> {column name: [values of every row]} from the .rrd file."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1  # the layout travels with the recording
    columns: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in reader.stream().to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name in ("log_time", "rerun.controls.RowId"):
                continue
            column = batch.column(name)
            if name == "session_time":  # nanosecond durations: keep the integers
                column = column.cast("int64")
            columns[chunk.entity_path][name].extend(column.to_pylist())
    return columns


def test_recording_holds_the_cells_entities(tmp_path):
    camera = CameraModel(640, 480, 520.0, 520.0, 319.5, 239.5)
    camera_in_base = look_at([0.5, 0.0, 1.0], [1.5, 0.0, 1.0])
    depth = np.full((480, 640), 1.0, np.float32)
    depth[:10] = np.nan
    grid = np.random.default_rng(1).normal(size=(37, 3))
    vertices = np.array([[1.5, 0, 0], [1.5, 1, 0], [1.5, 0, 1], [1.5, 1, 1]], float)
    triangles = np.array([[0, 1, 2], [1, 3, 2]])
    path = [look_at([1.3, y, 1.0], [1.5, y, 1.0]) for y in np.linspace(-0.5, 0.5, 11)]

    recorder = Recorder(tmp_path, "0001-test", ["cam0"])
    recorder.log_state("Starting", "Start")
    recorder.log_state("Execute", "SC")
    recorder.log_tcp(camera_in_base)
    recorder.log_capture("cam0", camera, camera_in_base, depth)
    recorder.log_grid_points("coarse", grid, counts=np.arange(37))
    recorder.log_surface("coarse", vertices, triangles)
    recorder.log_surface("fine", vertices, triangles)
    recorder.log_views([camera_in_base, camera_in_base])
    recorder.log_spray_path(path)
    recorder.log_text("coarse scan done", "INFO")
    recorder.log_timing("compute.fusion", 0.25)
    recorder.close()

    rrd = tmp_path / "recording.rrd"
    verified = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert verified.returncode == 0, verified.stderr

    data = read_back(rrd)

    def first(entity: str, column: str):
        """The first row's value (rows hold lists of instances; mono components hold one)."""
        return data[entity][column][0]

    assert data["/cell/state"]["TextLog:text"] == [["Starting (Start)"], ["Execute (SC)"]]
    assert data["/cell/log"]["TextLog:text"] == [["coarse scan done"]]
    assert data["/timing/compute/fusion"]["Scalars:scalars"] == [[0.25]]
    assert np.allclose(first("/world/tcp", "Transform3D:translation"), [[0.5, 0.0, 1.0]])
    cam = "/world/cameras/cam0"
    assert np.allclose(first(cam, "Transform3D:translation"), [[0.5, 0.0, 1.0]])
    rotation = np.reshape(first(cam, "Transform3D:mat3x3")[0], (3, 3), order="F")  # column-major
    assert np.allclose(rotation, camera_in_base[:3, :3], atol=1e-6)
    assert first(cam, "Pinhole:resolution") == [[320.0, 240.0]]  # logged at half resolution
    assert np.isclose(np.reshape(first(cam, "Pinhole:image_from_camera")[0], (3, 3), order="F")[0, 0], 260.0)
    assert first(cam, "DepthImage:meter") == [1000.0]  # uint16 millimetres
    points = np.array(first("/world/grid_points/coarse", "Points3D:positions"))
    assert points.shape == (37, 3) and np.allclose(points, grid, atol=1e-6)
    for name in ("coarse", "fine"):
        assert len(first(f"/world/surfaces/{name}", "Mesh3D:triangle_indices")) == 2
    assert len(first("/world/views", "Arrows3D:vectors")) == 2
    assert len(first("/world/spray_path", "LineStrips3D:strips")[0]) == 11
    assert len(data["/world/spray_path"]["session_time"]) == 1


def test_serve_hosts_the_recording_live_and_still_writes_the_file(tmp_path):
    import socket

    import rerun as rr

    port = free_port()
    recorder = Recorder(tmp_path, "0002-live", ["cam0"], serve=True, bind="127.0.0.1", grpc_port=port)
    assert recorder.uri is not None and str(port) in recorder.uri
    with socket.create_connection(("127.0.0.1", port), timeout=5):
        pass  # the gRPC server accepts viewers
    recorder.log_state("Idle")
    recorder.close()
    assert rr.__version__ == "0.41.0"
    from rerun.chunk import RrdReader

    entities = {chunk.entity_path for chunk in RrdReader(tmp_path / "recording.rrd").stream().to_chunks()}
    assert "/cell/state" in entities

    # the next session serves on the same port again; a port taken by something else means file only
    again = Recorder(tmp_path / "s2", "0003-live", ["cam0"], serve=True, bind="127.0.0.1", grpc_port=port)
    assert again.uri is not None
    again.close()
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", port))
        squatter.listen()
        busy = Recorder(tmp_path / "s3", "0004-busy", ["cam0"], serve=True, bind="127.0.0.1", grpc_port=port)
        busy.log_state("Execute")
        busy.close()
    assert busy.uri is None
    entities = {chunk.entity_path for chunk in RrdReader(tmp_path / "s3" / "recording.rrd").stream().to_chunks()}
    assert "/cell/state" in entities
