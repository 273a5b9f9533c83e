"""Read and write the contract formats of DESIGN.md: capture folders, calibration datasets, JSON.

Every write is atomic (a temporary sibling, fsync, then rename), so a crash never leaves a
half-written file or folder behind. Every read checks the contract and raises FormatError with one
line naming the file, the field and what was expected.

Inside the program a depth image is float32 metres along the optical axis with NaN where the camera
gave no measurement; on disk it is uint16 times depth_scale with 0 for no measurement.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellctl.errors import FormatError
from cellctl.geometry import pose_from_robtarget, quaternion_norm_error, robtarget_from_pose

log = logging.getLogger(__name__)

MOUNTS = ("eye_in_hand", "eye_to_hand")
# What a real cell can have: nothing it measures lies farther than this along an axis of the robot base
# frame (metres); images are at most this many pixels a side; a surface has at most this many elements.
CELL_EXTENT_M = 20.0
MAX_IMAGE_SIDE_PX = 16384
MAX_FOCAL_PX = 1e6  # a 600 mm lens on 1 um pixels; fx = 1e20 is a broken camera.json
MAX_SURFACE_ELEMENTS = 5_000_000  # read: ~1 GB (a 1e6-vertex, 2e6-triangle ASCII grid: 0.2 GB, 8 s)
# A surface finer than the planner's resolution (planning.surfaces.height_field's 10 mm grid) is merged on
# reading to vertices SURFACE_MERGE_M apart when it has more than SURFACE_MERGE_ABOVE triangles (the spray
# coverage's samples scale per triangle: 200 k triangles took 4.3 GB, 2 M were OOM-killed at 22.7 GB); what
# is left above MAX_SURFACE_TRIANGLES (10 m^2 at 10 mm) is more than a cell sprays and is refused.
SURFACE_MERGE_M = 0.01
SURFACE_MERGE_ABOVE = 100_000
MAX_SURFACE_TRIANGLES = 200_000
# the files write_capture puts in a capture folder: it replaces a folder only if it holds nothing else
CAPTURE_FILES = frozenset({"depth.png", "intensity.png", "camera.json", "pose.json"})
CAPTURE_REQUIRED = frozenset({"depth.png", "camera.json"})
CIRCLE_GRID_KINDS = ("circle_grid_modified", "circle_grid_symmetric", "circle_grid_asymmetric")
TARGET_KINDS = ("checkerboard", "charuco", *CIRCLE_GRID_KINDS)


# ---------------------------------------------------------------- atomic writes


def _umask_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


_FILE_MODE = _umask_file_mode()


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write data to path atomically; creates parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _FILE_MODE)  # mkstemp makes 0600; a written file gets the usual umask mode
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, payload: Any) -> Path:
    """Write JSON atomically (numpy arrays and scalars become lists and numbers)."""
    text = json.dumps(payload, indent=1, default=_json_default)
    return atomic_write_bytes(path, (text + "\n").encode())


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def write_png(path: str | Path, image: NDArray[Any]) -> Path:
    """Write an 8- or 16-bit image as PNG atomically."""
    import cv2

    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise FormatError(f"{path}: could not encode a {image.dtype} image of shape {image.shape} as PNG")
    return atomic_write_bytes(path, encoded.tobytes())


def replace_folder(
    staging: Path, final: Path, own: frozenset[str] | None = None, required: frozenset[str] = frozenset()
) -> Path:
    """Move a fully written staging folder into place, replacing any folder already there.

    own: the names this kind of folder holds; a folder there with anything else (or a file there) is not
    one we wrote (nor one without every name in required) and is left alone: FormatError, staging removed."""
    final.parent.mkdir(parents=True, exist_ok=True)
    if own is not None:
        try:
            check_replaceable(final, own, required)
        except FormatError:
            shutil.rmtree(staging, ignore_errors=True)
            raise
    if final.exists():
        trash = final.with_name(f".{final.name}.old-{os.getpid()}")
        os.replace(final, trash)
        os.replace(staging, final)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(staging, final)
    return final


def check_replaceable(final: Path, own: frozenset[str], required: frozenset[str] = frozenset()) -> None:
    """FormatError unless final is absent, empty, or a folder we wrote: only names in own, all of required."""
    if final.is_symlink() or (final.exists() and not final.is_dir()):
        raise FormatError(f"{final}: exists and is not a folder; name a new or empty folder")
    if not final.is_dir():
        return
    names = {p.name for p in final.iterdir()}
    foreign = sorted(names - own)
    if foreign:
        raise FormatError(
            f"{final}: exists and holds what this did not write ({', '.join(foreign[:3])}"
            f"{' ...' if len(foreign) > 3 else ''}); name a new or empty folder"
        )
    if names and not required <= names:
        raise FormatError(
            f"{final}: exists and is not a complete earlier one (no {', '.join(sorted(required - names))}); "
            "name a new or empty folder"
        )


def staging_folder(final: Path) -> Path:
    """A fresh hidden sibling folder of final to write into before replace_folder."""
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    staging.chmod(_FILE_MODE | ((_FILE_MODE & 0o444) >> 2))  # mkdtemp makes 0700: the umask's mode, searchable
    return staging


# ---------------------------------------------------------------- reading with clear errors


def read_json(path: str | Path, what: str = "file") -> Any:
    """Parse a JSON file; a missing or malformed file is a FormatError naming it."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{path}: missing {what}") from None
    except OSError as error:
        raise FormatError(f"{path}: cannot read {what}: {error.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        utf16 = data[:2] in (b"\xff\xfe", b"\xfe\xff")  # Windows PowerShell 5's Out-File writes UTF-16 with a BOM
        hint = "a UTF-16 file: save it as UTF-8" if utf16 else f"byte {error.start}: save it as UTF-8"
        raise FormatError(f"{path}: not UTF-8 text ({hint})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise FormatError(f"{path}: not valid JSON (line {error.lineno}: {error.msg})") from None
    except RecursionError:
        raise FormatError(f"{path}: JSON nested too deeply (arrays or objects within each other)") from None


MAX_IMAGE_PIXELS = 64_000_000  # a decoded image's pixels: 4000 x 3000 is 12 M (OpenCV's own cap: 2^30)
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int] | None:
    """A PNG's (width, height) from its IHDR chunk (its first 24 bytes: no decoding); None for another
    kind of file or one too short to say."""
    try:
        with path.open("rb") as stream:
            head = stream.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def read_image(
    path: str | Path, what: str = "image", size: tuple[int, int] | None = None, size_note: str = ""
) -> NDArray[Any]:
    """Read an 8- or 16-bit PNG (or other OpenCV image) unchanged. A PNG's size is checked from its
    header before it is decoded (a few hundred kB can decode to gigabytes): at most MAX_IMAGE_PIXELS,
    and (width, height) = size where given (size_note: what says so, for the message)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: missing {what}")
    header = png_size(path)
    if header is not None and size is not None and header != size:
        raise FormatError(f"{path}: image is {header[0]}x{header[1]} but {size_note or 'expected'} {size[0]}x{size[1]}")
    if header is not None and header[0] * header[1] > MAX_IMAGE_PIXELS:
        raise FormatError(f"{path}: image is {header[0]}x{header[1]}, over {MAX_IMAGE_PIXELS:,} pixels ({what})")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FormatError(f"{path}: not a readable image ({what})")
    return image


def _field(data: Any, key: str, source: Path, kind: type | tuple[type, ...], where: str = "") -> Any:
    if not isinstance(data, dict):
        raise FormatError(f"{source}: {where or 'top level'} must be a JSON object")
    name = f"{where}.{key}" if where else key
    if key not in data:
        raise FormatError(f"{source}: missing field '{name}'")
    value = data[key]
    if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise FormatError(f"{source}: field '{name}' must be a number, got {value!r}")
    if not isinstance(value, kind):
        expected = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise FormatError(f"{source}: field '{name}' must be {expected}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise FormatError(f"{source}: field '{name}' must be finite, got {value!r}")
    return value


def _number(data: Any, key: str, source: Path, where: str = "", positive: bool = False) -> float:
    value = float(_field(data, key, source, (int, float), where))
    if positive and value <= 0:
        name = f"{where}.{key}" if where else key
        raise FormatError(f"{source}: field '{name}' must be > 0, got {value:g}")
    return value


def _vector(data: Any, key: str, source: Path, length: int, where: str = "") -> list[float]:
    value = _field(data, key, source, list, where)
    name = f"{where}.{key}" if where else key
    if len(value) != length or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
    ):
        raise FormatError(f"{source}: field '{name}' must be {length} finite numbers, got {value!r}")
    return [float(v) for v in value]


# ---------------------------------------------------------------- camera model


def valid_stray_share(share: float) -> bool:
    """A lens's stray light share (camera.json "stray_share") is a finite number in [0, 0.5)."""
    return math.isfinite(share) and 0 <= share < 0.5


DEFAULT_UNAMBIGUOUS_RANGE_M = 6.0  # what a capture without "unambiguous_range_m" is read as (DESIGN.md)
# camera.json keys written when set, in this order (then stray_share and "device")
_OPTIONAL_CAMERA_KEYS = (
    "serial",
    "exposure_us",
    "frames_averaged",
    "temperature_c",
    "operating_mode",
    "modulation_hz",
    "unambiguous_range_m",
    "psf_sigma_px",
    "halo_sigma_px",
)


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics with OpenCV distortion (k1, k2, p1, p2, k3) and the depth encoding."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    depth_scale: float = 4000.0
    depth_kind: str = "z"
    serial: str | None = None
    exposure_us: float | None = None
    frames_averaged: int | None = None
    temperature_c: float | None = None
    stray_share: float | None = None  # the lens's stray light share (measured: cellctl optics)
    operating_mode: str | None = None  # the device's own Scan3dOperatingMode entry name
    modulation_hz: float | None = None  # the mode's (highest) modulation frequency
    unambiguous_range_m: float | None = None  # distances fold beyond this; readers assume 6.0 when absent
    device_model: str | None = None  # camera.json "device": {"model", "firmware"}
    device_firmware: str | None = None
    # the lens as `cellctl optics` measures it (cellctl.perception.lens): its core blur (sigma of the
    # sampled Gaussian on the complex signal, px) and the width of its stray-light halo (px)
    psf_sigma_px: float | None = None
    halo_sigma_px: float | None = None
    # the camera's distance error as `cellctl optics` measures it: rows (measured ray length m, error m:
    # measured minus true, its standard uncertainty m), distances increasing; camera.json
    # "distance_error": {"distance_m": [...], "error_m": [...], "sd_m": [...]}
    distance_error: tuple[tuple[float, float, float], ...] | None = None

    @property
    def range_m(self) -> float:
        """The unambiguous range, DEFAULT_UNAMBIGUOUS_RANGE_M where the capture does not say."""
        return DEFAULT_UNAMBIGUOUS_RANGE_M if self.unambiguous_range_m is None else self.unambiguous_range_m

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 3x3 intrinsic matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion_array(self) -> NDArray[np.float64]:
        return np.asarray(self.distortion, float)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion": list(self.distortion),
            "depth_scale": self.depth_scale,
            "depth_kind": self.depth_kind,
        }
        for key in (*_OPTIONAL_CAMERA_KEYS, "stray_share"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        if self.device_model is not None or self.device_firmware is not None:
            out["device"] = {"model": self.device_model, "firmware": self.device_firmware}
        if self.distance_error is not None:
            columns = list(zip(*self.distance_error, strict=True))
            out["distance_error"] = {
                key: list(column) for key, column in zip(DISTANCE_ERROR_KEYS, columns, strict=True)
            }
        return out

    @classmethod
    def from_dict(cls, data: Any, source: Path, need_depth: bool = True) -> CameraModel:
        width = int(_field(data, "width", source, int))
        height = int(_field(data, "height", source, int))
        if not (0 < width <= MAX_IMAGE_SIDE_PX and 0 < height <= MAX_IMAGE_SIDE_PX):
            raise FormatError(
                f"{source}: image size must be 1 to {MAX_IMAGE_SIDE_PX} pixels a side, got {width}x{height}"
            )
        intrinsics = {key: _number(data, key, source, positive=key in ("fx", "fy")) for key in ("fx", "fy", "cx", "cy")}
        _check_intrinsics(intrinsics, width, height, source)
        distortion = (0.0,) * 5
        if "distortion" in data:
            k1, k2, p1, p2, k3 = _vector(data, "distortion", source, 5)
            distortion = (k1, k2, p1, p2, k3)
        depth_scale = 4000.0
        depth_kind = "z"
        if need_depth or "depth_scale" in data:
            depth_scale = _number(data, "depth_scale", source, positive=True)
            if not 1 <= depth_scale <= 1e6:
                raise FormatError(
                    f"{source}: field 'depth_scale' must be 1 to 1e6 counts per metre (4000: 0.25 mm), "
                    f"got {depth_scale:g}"
                )
        if need_depth or "depth_kind" in data:
            depth_kind = _field(data, "depth_kind", source, str)
            if depth_kind != "z":
                raise FormatError(f"{source}: field 'depth_kind' must be \"z\", got {depth_kind!r}")
        optional: dict[str, Any] = {}
        if data.get("serial") is not None:
            optional["serial"] = str(data["serial"])
        if data.get("exposure_us") is not None:
            optional["exposure_us"] = _number(data, "exposure_us", source, positive=True)
        if data.get("frames_averaged") is not None:
            optional["frames_averaged"] = int(_field(data, "frames_averaged", source, int))
        if data.get("temperature_c") is not None:
            optional["temperature_c"] = _number(data, "temperature_c", source)
        if data.get("stray_share") is not None:
            share = _number(data, "stray_share", source)
            if not valid_stray_share(share):
                raise FormatError(f"{source}: field 'stray_share' must be a share in [0, 0.5), got {share:g}")
            optional["stray_share"] = share
        if data.get("operating_mode") is not None:
            optional["operating_mode"] = _field(data, "operating_mode", source, str)
        for key in ("modulation_hz", "unambiguous_range_m", "psf_sigma_px", "halo_sigma_px"):
            if data.get(key) is not None:
                optional[key] = _number(data, key, source, positive=True)
        _check_camera_physics(optional, width, height, source)
        if data.get("distance_error") is not None:
            optional["distance_error"] = distance_error_rows(data["distance_error"], source)
        if data.get("device") is not None:
            device = _field(data, "device", source, dict)
            for key in ("model", "firmware"):
                if device.get(key) is not None:
                    optional[f"device_{key}"] = _field(device, key, source, str, "device")
        return cls(
            width,
            height,
            intrinsics["fx"],
            intrinsics["fy"],
            intrinsics["cx"],
            intrinsics["cy"],
            distortion=distortion,
            depth_scale=depth_scale,
            depth_kind=depth_kind,
            **optional,
        )


DISTANCE_ERROR_KEYS = ("distance_m", "error_m", "sd_m")


def distance_error_rows(table: Any, source: Path | str) -> tuple[tuple[float, float, float], ...]:
    """camera.json "distance_error": equally long lists of finite numbers, at least two rows, distances
    positive and increasing, errors within 0.1 m, uncertainties not negative."""
    where = f"{source}: field 'distance_error'"
    if not isinstance(table, dict) or any(not isinstance(table.get(key), list) for key in DISTANCE_ERROR_KEYS):
        raise FormatError(f"{where} must be an object of lists {', '.join(DISTANCE_ERROR_KEYS)}")
    columns = [table[key] for key in DISTANCE_ERROR_KEYS]
    if len({len(column) for column in columns}) != 1 or len(columns[0]) < 2:
        raise FormatError(f"{where}: {', '.join(DISTANCE_ERROR_KEYS)} must be equally long, at least 2 entries")
    try:
        values = np.array(columns, dtype=float)
    except (TypeError, ValueError):
        raise FormatError(f"{where}: entries must be numbers") from None
    distance, error, sd = values
    if not np.all(np.isfinite(values)) or np.any(distance <= 0) or np.any(np.diff(distance) <= 0):
        raise FormatError(f"{where}: distance_m must be positive and increasing, every entry finite")
    if np.any(np.abs(error) > 0.1) or np.any(sd < 0):
        raise FormatError(f"{where}: error_m must lie within 0.1 m and sd_m must not be negative")
    return tuple((float(d), float(e), float(u)) for d, e, u in zip(distance, error, sd, strict=True))


# camera.json's optics and modulation a ToF camera can have (a value outside is a typo or a unit slip: a
# psf_sigma_px of 50 moved every point 4 cm without a word): the lens model's core kernel (+-3 px taps)
# holds a blur up to 1.5 px (a Helios core measures 0.3-0.9 px); the halo is wider than 2 px and at most
# the image's diagonal; a modulation of 1 to 500 MHz (a Helios runs 15-100 MHz), a range of 0.1 to 1000 m
CAMERA_PHYSICS = {
    "psf_sigma_px": (0.0, 1.5, "px (the lens core's blur; a Helios measures 0.3-0.9)"),
    "modulation_hz": (1e6, 5e8, "Hz (1 to 500 MHz; a Helios runs 15-100 MHz)"),
    "unambiguous_range_m": (0.1, 1000.0, "m (the distance the phase folds at)"),
}


def _check_camera_physics(optional: dict[str, Any], width: int, height: int, source: Path) -> None:
    """camera.json's psf_sigma_px, halo_sigma_px, modulation_hz and unambiguous_range_m within what a ToF
    camera can have (CAMERA_PHYSICS; the halo from 2 px to the image's diagonal)."""
    bounds = {**CAMERA_PHYSICS, "halo_sigma_px": (2.0, math.hypot(width, height), "px (2 px to the image's diagonal)")}
    for key, (low, high, unit) in bounds.items():
        value = optional.get(key)
        if value is not None and not low <= value <= high:
            raise FormatError(f"{source}: field '{key}' must be {low:g} to {high:g} {unit}, got {value:g}")


def _check_intrinsics(intrinsics: dict[str, float], width: int, height: int, source: Path) -> None:
    """A real lens: fx, fy at least a tenth of the image side (a field of view under 157 degrees) and at
    most MAX_FOCAL_PX; the principal point on the image (a point off it shifts every ray)."""
    for key, side in (("fx", width), ("fy", height)):
        if not side / 10 <= intrinsics[key] <= MAX_FOCAL_PX:
            raise FormatError(
                f"{source}: field '{key}' must be {side / 10:g} to {MAX_FOCAL_PX:g} px for an image {side} px "
                f"across (a field of view under 157 degrees), got {intrinsics[key]:g}"
            )
    for key, side in (("cx", width), ("cy", height)):
        if not 0 <= intrinsics[key] <= side:
            raise FormatError(
                f"{source}: field '{key}' must lie on the image (0 to {side} px: the principal point), "
                f"got {intrinsics[key]:g}"
            )


def read_camera(path: str | Path, need_depth: bool = True) -> CameraModel:
    path = Path(path)
    return CameraModel.from_dict(read_json(path, "camera.json"), path, need_depth=need_depth)


# ---------------------------------------------------------------- poses


def read_tcp(data: Any, source: Path, where: str = "tcp") -> NDArray[np.float64]:
    """A {"pos_mm", "quat_wxyz"} object as a 4x4 SI pose (tcp_in_base)."""
    if not isinstance(data, dict):
        raise FormatError(f"{source}: field '{where}' must be an object with pos_mm and quat_wxyz")
    pos_mm = _vector(data, "pos_mm", source, 3, where)
    if max(abs(v) for v in pos_mm) > CELL_EXTENT_M * 1000:
        raise FormatError(
            f"{source}: field '{where}.pos_mm' must lie in the cell (within {CELL_EXTENT_M * 1000:g} mm of the "
            f"robot base along each axis), got {pos_mm}"
        )
    quat = _vector(data, "quat_wxyz", source, 4, where)
    norm = quaternion_norm_error(quat)
    if norm is not None:
        raise FormatError(f"{source}: field '{where}.quat_wxyz' must be a unit quaternion, has norm {norm:.6f}")
    return pose_from_robtarget(pos_mm, quat)


METRES_AS_MM_M = 0.05  # every flange within this of the robot's base origin: pos_mm was written in metres


def metres_as_millimetres(tcps_in_base: list[NDArray[Any]]) -> float | None:
    """The farthest flange's distance from the robot's base origin (m) when every one of the poses lies
    within METRES_AS_MM_M of it, where no flange can be (pos_mm written in metres); else None."""
    if not tcps_in_base:
        return None
    farthest = max(float(np.linalg.norm(np.asarray(tcp)[:3, 3])) for tcp in tcps_in_base)
    return farthest if farthest < METRES_AS_MM_M else None


def tcp_to_dict(tcp_in_base: NDArray[Any]) -> dict[str, list[float]]:
    pos_mm, quat = robtarget_from_pose(tcp_in_base)
    return {"pos_mm": pos_mm, "quat_wxyz": quat}


def read_joints(data: Any, source: Path, where: str = "") -> NDArray[np.float64] | None:
    """The optional "joints_deg" of a pose.json or a poses.json entry (the controller's joints at the
    capture, degrees) in radians; None when the file does not give them."""
    if not isinstance(data, dict) or "joints_deg" not in data:
        return None
    return np.radians(_vector(data, "joints_deg", source, 6, where))


def joints_to_list(joints_rad: NDArray[Any]) -> list[float]:
    return [round(float(v), 6) for v in np.degrees(np.asarray(joints_rad, float).reshape(6))]


@dataclass(frozen=True)
class CapturePose:
    """Which camera took a capture, where the robot's TCP was (tcp_in_base, SI) and, when the cell
    recorded them, the joints the controller reported there (radians): the pose alone does not say
    which inverse-kinematics branch the arm was in, and a real arm's error differs between them."""

    camera: str
    tcp_in_base: NDArray[np.float64]
    joints_rad: NDArray[np.float64] | None = None


# ---------------------------------------------------------------- capture folder


@dataclass
class Capture:
    """One depth frame (possibly averaged) with its intrinsics and, optionally, its pose."""

    name: str
    depth_m: NDArray[np.float32]
    camera: CameraModel
    intensity: NDArray[Any] | None = None
    pose: CapturePose | None = None
    metadata: dict[str, Any] = field(default_factory=dict)


def read_capture(folder: str | Path) -> Capture:
    """Read a capture folder (depth.png, camera.json, optional intensity.png and pose.json)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"{folder}: not a capture folder (no such directory)")
    camera = read_camera(folder / "camera.json")
    size = (camera.width, camera.height)
    raw = read_image(folder / "depth.png", "depth image", size, "camera.json says")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise FormatError(
            f"{folder / 'depth.png'}: depth must be a single-channel uint16 PNG, got {raw.dtype} with shape {raw.shape}"
        )
    if raw.shape != (camera.height, camera.width):
        raise FormatError(
            f"{folder / 'depth.png'}: image is {raw.shape[1]}x{raw.shape[0]} but camera.json says "
            f"{camera.width}x{camera.height}"
        )
    depth_m = raw.astype(np.float32) / np.float32(camera.depth_scale)
    depth_m[raw == 0] = np.nan
    farthest = float(raw.max()) / camera.depth_scale
    if camera.unambiguous_range_m is not None and farthest > 1.02 * camera.unambiguous_range_m + 0.02:
        # z along the axis is at most the ray's length, which folds below the unambiguous range
        raise FormatError(
            f"{folder / 'camera.json'}: field 'unambiguous_range_m' is {camera.unambiguous_range_m:g} m but "
            f"depth.png holds depths to {farthest:.3g} m (a camera reports none beyond its range)"
        )
    intensity = None
    if (folder / "intensity.png").exists():
        intensity = read_image(folder / "intensity.png", "intensity image", size, "camera.json says")
        if intensity.shape[:2] != raw.shape:
            raise FormatError(
                f"{folder / 'intensity.png'}: image is {intensity.shape[1]}x{intensity.shape[0]}, "
                f"expected {camera.width}x{camera.height} like depth.png"
            )
    pose = None
    if (folder / "pose.json").exists():
        pose = read_capture_pose(folder / "pose.json")
    return Capture(folder.name, depth_m, camera, intensity, pose)


def read_capture_pose(path: Path) -> CapturePose:
    data = read_json(path, "pose.json")
    camera = _field(data, "camera", path, str)
    return CapturePose(camera, read_tcp(_field(data, "tcp", path, dict), path), read_joints(data, path))


def encode_depth(depth_m: NDArray[Any], depth_scale: float) -> NDArray[np.uint16]:
    """Metres (NaN = none) to the uint16 encoding; values beyond the range become 0 (none)."""
    scaled = np.asarray(depth_m, np.float64) * depth_scale
    valid = np.isfinite(scaled) & (scaled >= 0.5) & (scaled <= 65535)
    raw = np.zeros(scaled.shape, np.uint16)
    raw[valid] = np.round(scaled[valid]).astype(np.uint16)
    return raw


def write_capture(folder: str | Path, capture: Capture) -> Path:
    """Write a capture folder atomically: it appears whole under its final name or not at all."""
    final = Path(folder)
    staging = staging_folder(final)
    try:
        write_png(staging / "depth.png", encode_depth(capture.depth_m, capture.camera.depth_scale))
        if capture.intensity is not None:
            write_png(staging / "intensity.png", capture.intensity)
        write_json(staging / "camera.json", capture.camera.to_dict())
        if capture.pose is not None:
            pose: dict[str, Any] = {"camera": capture.pose.camera, "tcp": tcp_to_dict(capture.pose.tcp_in_base)}
            if capture.pose.joints_rad is not None:
                pose["joints_deg"] = joints_to_list(capture.pose.joints_rad)
            write_json(staging / "pose.json", pose)
        return replace_folder(staging, final, CAPTURE_FILES, CAPTURE_REQUIRED)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


# ---------------------------------------------------------------- calibration dataset


@dataclass(frozen=True)
class TargetSpec:
    """A planar calibration target: a checkerboard, a ChArUco board or a circle grid.

    Circle grids (target.json {"kind", "rows", "cols", "spacing_m"}) keep their dot spacing in
    square_m and (cols, rows) of dots in dots; an asymmetric grid's spacing is OpenCV's: between
    rows, half the distance between the dots of a row.
    """

    kind: str
    square_m: float
    inner_corners: tuple[int, int] | None = None  # checkerboard: (cols, rows) of inner corners
    squares: tuple[int, int] | None = None  # charuco: (cols, rows) of squares
    marker_m: float | None = None
    dictionary: str | None = None
    dots: tuple[int, int] | None = None  # circle grids: (cols, rows) of dots

    def to_dict(self) -> dict[str, Any]:
        if self.kind in CIRCLE_GRID_KINDS:
            assert self.dots is not None
            return {"kind": self.kind, "rows": self.dots[1], "cols": self.dots[0], "spacing_m": self.square_m}
        if self.kind == "checkerboard":
            assert self.inner_corners is not None  # from_dict and the constructors give a checkerboard its grid
            return {"kind": self.kind, "inner_corners": list(self.inner_corners), "square_m": self.square_m}
        assert self.squares is not None
        return {
            "kind": self.kind,
            "squares": list(self.squares),
            "square_m": self.square_m,
            "marker_m": self.marker_m,
            "dictionary": self.dictionary,
        }

    @classmethod
    def from_dict(cls, data: Any, source: Path) -> TargetSpec:
        kind = _field(data, "kind", source, str)
        if kind not in TARGET_KINDS:
            raise FormatError(f"{source}: field 'kind' must be one of {', '.join(TARGET_KINDS)}, got {kind!r}")
        if kind in CIRCLE_GRID_KINDS:
            spacing_m = _number(data, "spacing_m", source, positive=True)
            dots = (_count(data, "cols", source, 2), _count(data, "rows", source, 2))
            return cls(kind, spacing_m, dots=dots)
        square_m = _number(data, "square_m", source, positive=True)
        if kind == "checkerboard":
            return cls(kind, square_m, inner_corners=_grid_size(data, "inner_corners", source, 2))
        marker_m = _number(data, "marker_m", source, positive=True)
        if marker_m >= square_m:
            raise FormatError(
                f"{source}: field 'marker_m' must be smaller than square_m ({square_m:g}), got {marker_m:g}"
            )
        dictionary = _field(data, "dictionary", source, str)
        if not dictionary.startswith("DICT_"):
            raise FormatError(
                f"{source}: field 'dictionary' must name an OpenCV dictionary such as DICT_6X6_250, got {dictionary!r}"
            )
        squares = _grid_size(data, "squares", source, 2)
        holds = dictionary_size(dictionary)
        markers = squares[0] * squares[1] // 2  # a ChArUco board's white squares carry its markers
        if holds is not None and markers > holds:
            raise FormatError(
                f"{source}: field 'squares' {list(squares)} needs {markers} markers,"
                f" more than {dictionary} holds ({holds})"
            )
        return cls(kind, square_m, squares=squares, marker_m=marker_m, dictionary=dictionary)


MAX_GRID = 100  # a target's columns or rows (squares, inner corners, dots) at most: a printable board

# How many markers the OpenCV dictionaries that are not named DICT_<n>X<n>_<count> hold.
_DICTIONARY_SIZES = {
    "DICT_ARUCO_ORIGINAL": 1024,
    "DICT_APRILTAG_16H5": 30,
    "DICT_APRILTAG_25H9": 35,
    "DICT_APRILTAG_36H10": 2320,
    "DICT_APRILTAG_36H11": 587,
    "DICT_ARUCO_MIP_36H12": 250,
}


def dictionary_size(dictionary: str) -> int | None:
    """How many markers an OpenCV ArUco dictionary holds (None for a name it does not know)."""
    name = dictionary.upper()
    if name in _DICTIONARY_SIZES:
        return _DICTIONARY_SIZES[name]
    parts = name.split("_")
    if len(parts) == 3 and parts[2].isdigit() and "X" in parts[1]:
        return int(parts[2])
    return None


def _count(data: Any, key: str, source: Path, minimum: int) -> int:
    value = _field(data, key, source, int)
    if isinstance(value, bool) or not minimum <= value <= MAX_GRID:
        raise FormatError(f"{source}: field '{key}' must be an integer {minimum} to {MAX_GRID}, got {value!r}")
    return int(value)


def _grid_size(data: Any, key: str, source: Path, minimum: int) -> tuple[int, int]:
    value = _field(data, key, source, list)
    if len(value) != 2 or not all(
        isinstance(v, int) and not isinstance(v, bool) and minimum <= v <= MAX_GRID for v in value
    ):
        raise FormatError(
            f"{source}: field '{key}' must be [cols, rows], two integers {minimum} to {MAX_GRID}, got {value!r}"
        )
    return int(value[0]), int(value[1])


@dataclass(frozen=True)
class CalibrationView:
    """One robot pose of a calibration dataset and the image taken there (joints_rad: the controller's
    joints there, radians, when the dataset gives them)."""

    image: str
    tcp_in_base: NDArray[np.float64]
    joints_rad: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class CalibrationDataset:
    folder: Path
    mount: str
    views: tuple[CalibrationView, ...]
    camera: CameraModel
    target: TargetSpec

    def load_image(self, view: CalibrationView) -> NDArray[Any]:
        return read_image(self.folder / view.image, f"calibration image named in {self.folder / 'poses.json'}")


def read_calibration_dataset(folder: str | Path) -> CalibrationDataset:
    """Read and check a calibration dataset folder; every image it names must exist."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"{folder}: not a calibration dataset (no such directory)")
    poses_path = folder / "poses.json"
    data = read_json(poses_path, "poses.json")
    mount = _field(data, "mount", poses_path, str)
    if mount not in MOUNTS:
        raise FormatError(f"{poses_path}: field 'mount' must be one of {', '.join(MOUNTS)}, got {mount!r}")
    entries = _field(data, "poses", poses_path, list)
    if not entries:
        raise FormatError(f"{poses_path}: field 'poses' is empty; a calibration needs at least 6 poses")
    views = []
    for index, entry in enumerate(entries):
        where = f"poses[{index}]"
        image = _field(entry, "image", poses_path, str, where)
        tcp = read_tcp(_field(entry, "tcp", poses_path, dict, where), poses_path, f"{where}.tcp")
        if not (folder / image).is_file():
            raise FormatError(f"{poses_path}: field '{where}.image' names {image}, which is not in {folder}")
        views.append(CalibrationView(image, tcp, read_joints(entry, poses_path, where)))
    camera = read_camera(folder / "camera.json", need_depth=False)
    target_path = folder / "target.json"
    target = TargetSpec.from_dict(read_json(target_path, "target.json"), target_path)
    return CalibrationDataset(folder, mount, tuple(views), camera, target)


def write_calibration_dataset(
    folder: str | Path,
    mount: str,
    camera: CameraModel,
    target: TargetSpec,
    images: list[tuple[str, NDArray[Any], NDArray[Any]]],
    joints_rad: list[NDArray[Any] | None] | None = None,
) -> Path:
    """Write a dataset atomically from (image name, image, tcp_in_base) triples; joints_rad: the
    controller's joints at each (poses.json "joints_deg"), where known."""
    if mount not in MOUNTS:
        raise ValueError(f"mount must be one of {MOUNTS}, got {mount!r}")
    final = Path(folder)
    staging = staging_folder(final)
    try:
        poses = []
        for index, (name, image, tcp_in_base) in enumerate(images):
            write_png(staging / name, image)
            entry: dict[str, Any] = {"image": name, "tcp": tcp_to_dict(tcp_in_base)}
            joints = joints_rad[index] if joints_rad is not None else None
            if joints is not None:
                entry["joints_deg"] = joints_to_list(joints)
            poses.append(entry)
        write_json(staging / "poses.json", {"mount": mount, "poses": poses})
        write_json(staging / "camera.json", camera.to_dict())
        write_json(staging / "target.json", target.to_dict())
        return replace_folder(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


# ---------------------------------------------------------------- calibration result


def read_camera_in_tcp(path: str | Path) -> NDArray[np.float64]:
    """The camera_in_tcp matrix of a calibration result (what `cellctl calibrate` wrote)."""
    path = Path(path)
    data = read_json(path, "calibration")
    matrix = read_matrix(data, "camera_in_tcp", path)
    return matrix


def read_matrix(data: Any, key: str, source: Path) -> NDArray[np.float64]:
    """A 4x4 rigid transform field, checked for shape and a proper rotation."""
    from cellctl.geometry import is_rotation

    value = _field(data, key, source, list)
    try:
        matrix = np.asarray(value, float)
    except (TypeError, ValueError):
        raise FormatError(f"{source}: field '{key}' must be a 4x4 matrix of numbers") from None
    if matrix.shape != (4, 4):
        raise FormatError(f"{source}: field '{key}' must be a 4x4 matrix of finite numbers, got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        i, j = (int(k) for k in np.argwhere(~np.isfinite(matrix))[0])
        raise FormatError(
            f"{source}: field '{key}' must be a 4x4 matrix of finite numbers, got {matrix[i, j]} at [{i}][{j}]"
        )
    if not is_rotation(matrix[:3, :3], 1e-4) or not np.allclose(matrix[3], [0, 0, 0, 1]):
        raise FormatError(f"{source}: field '{key}' is not a rigid transform (rotation part not orthonormal)")
    return matrix


# ---------------------------------------------------------------- pose sets


@dataclass(frozen=True)
class PoseSet:
    """Named TCP poses (tcp_in_base, SI) in order, e.g. the coarse scan or calibration poses.

    On disk (YAML or JSON): {"tool": "tool0", "poses": [{"name": "p00", "pos_mm": [x, y, z],
    "quat_wxyz": [w, x, y, z]}, ...]}, positions in mm as the controller takes them.
    """

    names: tuple[str, ...]
    tcp_in_base: tuple[NDArray[np.float64], ...]
    tool: str = "tool0"

    def __len__(self) -> int:
        return len(self.names)


def read_pose_set(path: str | Path) -> PoseSet:
    path = Path(path)
    if path.suffix in (".yaml", ".yml"):
        import yaml

        if not path.is_file():
            raise FormatError(f"{path}: missing pose set")
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as error:
            raise FormatError(f"{path}: not valid YAML ({getattr(error, 'problem', error)})") from None
    else:
        data = read_json(path, "pose set")
    entries = _field(data, "poses", path, list)
    if not entries:
        raise FormatError(f"{path}: field 'poses' is empty")
    tool = data.get("tool", "tool0")
    names, poses = [], []
    for index, entry in enumerate(entries):
        where = f"poses[{index}]"
        names.append(str(entry.get("name", f"p{index:02d}")) if isinstance(entry, dict) else "")
        poses.append(read_tcp(entry, path, where))
    return PoseSet(tuple(names), tuple(poses), str(tool))


def write_pose_set(path: str | Path, pose_set: PoseSet, comment: str = "") -> Path:
    """Write a pose set as YAML (or JSON for a .json path), atomically."""
    path = Path(path)
    entries = [
        {"name": name, **tcp_to_dict(pose)} for name, pose in zip(pose_set.names, pose_set.tcp_in_base, strict=True)
    ]
    payload = {"tool": pose_set.tool, "poses": entries}
    if path.suffix == ".json":
        return write_json(path, payload)
    import yaml

    header = "".join(f"# {line}\n" for line in comment.splitlines())
    return atomic_write_bytes(path, (header + yaml.safe_dump(payload, sort_keys=False)).encode())


# ---------------------------------------------------------------- surfaces


@dataclass
class Surface:
    """A triangle surface in the robot base frame (metres), with optional per-vertex normals."""

    vertices: NDArray[np.float64]  # (N, 3)
    triangles: NDArray[np.int64]  # (M, 3) vertex indices
    normals: NDArray[np.float64] | None = None  # (N, 3) unit, pointing towards the sprayed side

    @property
    def area_m2(self) -> float:
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def read_surface(path: str | Path) -> Surface:
    """Read a triangle surface (.ply, .obj, ... as Open3D reads them)."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: missing surface file")
    if path.suffix.lower() == ".ply":
        check_ply_header(path)
    elif path.stat().st_size > MAX_SURFACE_ELEMENTS * 40:
        raise FormatError(f"{path}: {path.stat().st_size} bytes is more than a cell's surface has")
    mesh = o3d.io.read_triangle_mesh(str(path))  # type: ignore[arg-type]  # stubs say PathLike; str is read
    if len(mesh.triangles) == 0:
        raise FormatError(f"{path}: not a triangle surface (no triangles read)")
    vertices = np.asarray(mesh.vertices, float)
    if not np.all(np.isfinite(vertices)):
        raise FormatError(f"{path}: vertices must be finite numbers (found NaN or infinity)")
    read = len(mesh.triangles)
    if read > SURFACE_MERGE_ABOVE and np.abs(vertices).max() <= CELL_EXTENT_M:
        mesh = mesh.simplify_vertex_clustering(SURFACE_MERGE_M)
        if len(mesh.triangles) > MAX_SURFACE_TRIANGLES:
            raise FormatError(
                f"{path}: {read} triangles, still {len(mesh.triangles)} with vertices merged "
                f"{SURFACE_MERGE_M * 1000:g} mm apart: more than a cell's surface (at most {MAX_SURFACE_TRIANGLES})"
            )
        log.info(
            "%s: %d triangles merged to %d (vertices %g mm apart)",
            path,
            read,
            len(mesh.triangles),
            1000 * SURFACE_MERGE_M,
        )
        vertices = np.asarray(mesh.vertices, float)
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    if np.abs(vertices).max() > CELL_EXTENT_M or extent.max() > CELL_EXTENT_M:
        raise FormatError(
            f"{path}: the surface must lie in the cell, robot base frame in metres (within {CELL_EXTENT_M:g} m), "
            f"but it spans {extent.max():.4g} with coordinates up to {np.abs(vertices).max():.4g} "
            "(millimetres? scale it by 0.001)"
        )
    normals = np.asarray(mesh.vertex_normals, float) if mesh.has_vertex_normals() else None
    if normals is not None and read > SURFACE_MERGE_ABOVE:  # merged normals are means of unit ones
        normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return Surface(vertices, np.asarray(mesh.triangles, np.int64), normals)


_PLY_SIZES = {
    **dict.fromkeys(("char", "uchar", "int8", "uint8"), 1),
    **dict.fromkeys(("short", "ushort", "int16", "uint16"), 2),
    **dict.fromkeys(("int", "uint", "float", "int32", "uint32", "float32"), 4),
    **dict.fromkeys(("double", "float64"), 8),
}


def check_ply_header(path: Path) -> None:
    """The element counts of a PLY header, checked against the file's size before anything is allocated:
    each element takes at least its properties' bytes (binary; a list at least its count) or two
    characters a property (ASCII), and no element has more than MAX_SURFACE_ELEMENTS."""
    with path.open("rb") as handle:
        head = handle.read(65536)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise FormatError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header in its first 64 kB)")
    body = path.stat().st_size - (end + len(b"end_header"))
    binary = False
    elements: list[tuple[str, int, int]] = []  # name, count, least bytes each
    for number, raw in enumerate(head[:end].decode("ascii", "replace").splitlines(), 1):
        words = raw.split()
        if words[:1] == ["format"] and len(words) > 1:
            binary = words[1] != "ascii"
        elif words[:1] == ["element"]:
            if len(words) != 3 or not words[2].isdigit():
                raise FormatError(f"{path}: PLY header line {number} must be 'element NAME COUNT', got {raw!r}")
            elements.append((words[1], int(words[2]), 0))
        elif words[:1] == ["property"] and elements:
            name, count, least = elements[-1]
            size = _PLY_SIZES.get(words[2] if words[1:2] == ["list"] and len(words) > 2 else words[-2], 1)
            elements[-1] = (name, count, least + (size if binary else 2))
    for name, count, _ in elements:
        if count > MAX_SURFACE_ELEMENTS:
            raise FormatError(
                f"{path}: the PLY header claims {count} {name} elements; a cell's surface has at most "
                f"{MAX_SURFACE_ELEMENTS}"
            )
    needed = sum(count * max(least, 1) for _, count, least in elements)
    if needed > body:
        counts = ", ".join(f"{count} {name}" for name, count, _ in elements)
        raise FormatError(
            f"{path}: the PLY header claims {counts}, which need at least {needed} bytes, "
            f"but the file holds {body} after its header (truncated or a wrong header)"
        )


def write_surface(path: str | Path, surface: Surface) -> Path:
    """Write a triangle surface as binary PLY, atomically."""
    import open3d as o3d

    path = Path(path)
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(surface.vertices, float)),
        o3d.utility.Vector3iVector(np.asarray(surface.triangles, np.int32)),
    )
    if surface.normals is not None:
        mesh.vertex_normals = o3d.utility.Vector3dVector(np.asarray(surface.normals, float))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.fchmod(fd, _FILE_MODE)
    os.close(fd)
    try:
        if not o3d.io.write_triangle_mesh(tmp, mesh, write_ascii=False):  # type: ignore[arg-type]  # str works
            raise FormatError(f"{path}: could not write the surface")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
