"""The cell configuration: YAML parsed once into typed, validated dataclasses.

Validation is driven by the dataclasses' type hints, so a section is declared once and checked
everywhere: an unknown key, a wrong type or a value out of range raises ConfigError with one line
that names the file, the dotted field and what was expected. Nothing deeper reads raw dicts.

Bounds live in the type hints too, one mechanism for every field: `Annotated[float, Range(0.2, 60, "s")]`
bounds a number by what a real cell can have, `Check(problem)` says what a range cannot (an IP network,
joint limits) and `ConfigFile(reader)` marks a file the config names, read when the config is loaded.
`__post_init__` keeps only the checks that relate fields (a unit quaternion, unique camera names).

A relative file is looked for beside the config, then in the config/ shipped with cellctl (its pose sets),
so that a cell.yaml copied alone to /etc/cellctl works. `cellctl run --set plc.port=1502` overrides one
value before validation (see apply_override).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import ipaddress
import math
import re
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar, cast

import numpy as np

from cellctl.errors import ConfigError
from cellctl.formats import CELL_EXTENT_M, read_pose_set
from cellctl.geometry import make_transform, quat_to_matrix, quaternion_norm_error

PROJECT_DIR = Path(__file__).resolve().parent.parent
# config/ and sequences/ ship inside the package (cellctl/shipped links to them in a checkout)
SHIPPED_DIR = Path(__file__).resolve().parent / "shipped"
SHIPPED_CONFIG_DIR = (SHIPPED_DIR / "config").resolve()
SHIPPED_SEQUENCES_DIR = (SHIPPED_DIR / "sequences").resolve()
DEFAULT_CONFIG = SHIPPED_CONFIG_DIR / "cell.yaml"
CONFIG_MAX_BYTES = 1_000_000  # a cell config is a few kB of YAML


# ---------------------------------------------------------------- sections


def _g(value: float) -> str:
    return f"{value:g}"


@dataclass(frozen=True)
class Range:
    """A field's bounds, in its type hint: Annotated[float, Range(0.2, 60.0, "s")] (ints too).

    low and high are inclusive unless open_low / open_high; the unit is said in the message."""

    low: float
    high: float
    unit: str = ""
    open_low: bool = False
    open_high: bool = False

    def problem(self, value: Any) -> str | None:
        """None when value lies within the bounds, else what was expected."""
        above = value > self.low if self.open_low else value >= self.low
        below = value < self.high if self.open_high else value <= self.high
        if above and below:
            return None
        unit = f" {self.unit}" if self.unit else ""
        if self.open_low or self.open_high:
            low = f"> {_g(self.low)}" if self.open_low else f">= {_g(self.low)}"
            high = f"< {_g(self.high)}" if self.open_high else f"<= {_g(self.high)}"
            return f"{low} and {high}{unit}"
        return f"between {_g(self.low)} and {_g(self.high)}{unit}"


@dataclass(frozen=True)
class Check:
    """A check a range cannot say, in a field's type hint: problem(value) -> what was expected, or None."""

    problem: Callable[[Any], str | None]


@dataclass(frozen=True)
class ConfigFile:
    """Marks a string field as a file the config names: load_config resolves it (CellConfig.resolve) and
    reads it with reader (FormatError -> ConfigError naming the field), before anything uses it."""

    what: str
    reader: Callable[[Path], Any]


def _ip_network_problem(value: str) -> str | None:
    try:
        ipaddress.ip_network(value, strict=False)
    except ValueError:
        return "an IP address or a CIDR network (e.g. 192.168.10.20 or 192.168.10.0/24)"
    return None


def _joint_limits_problem(joints_deg: tuple[float, ...]) -> str | None:
    from cellctl.kinematics import JOINT_LIMITS_DEG

    for index, (value, (low, high)) in enumerate(zip(joints_deg, JOINT_LIMITS_DEG, strict=True)):
        if not low <= value <= high:
            return f"within the IRB 4600's joint limits (joint {index + 1}: {low:g} to {high:g} deg)"
    return None


def _at_most(count: int, what: str) -> Check:
    return Check(lambda items: None if len(items) <= count else f"at most {count} {what}")


Metres = Annotated[float, Range(-CELL_EXTENT_M, CELL_EXTENT_M, "m")]  # a coordinate in the cell
BoxSize = Annotated[float, Range(0.0, 2 * CELL_EXTENT_M, "m", open_low=True)]
Port = Annotated[int, Range(1, 65535)]
Timeout = Annotated[float, Range(0.1, 600.0, "s")]
TcpSpeed = Annotated[float, Range(0.0, 7000.0, "mm/s", open_low=True)]  # RAPID's v7000 is the fastest speeddata


def _check_unit_quaternion(quat_wxyz: tuple[float, float, float, float]) -> None:
    norm = quaternion_norm_error(quat_wxyz)
    if norm is not None:
        raise ValueError(f"quat_wxyz must be a unit quaternion, has norm {norm:.4f}")


@dataclass(frozen=True)
class PoseConfig:
    """A rigid transform written as a position (m) and a unit quaternion (w, x, y, z)."""

    pos_m: tuple[Metres, Metres, Metres] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _check_unit_quaternion(self.quat_wxyz)

    @property
    def matrix(self) -> np.ndarray:
        return make_transform(quat_to_matrix(self.quat_wxyz), self.pos_m)


@dataclass(frozen=True)
class PlcConfig:
    transport: Literal["tcp", "rtu"] = "tcp"
    host: str = "127.0.0.1"
    port: Port = 5020
    serial_port: str = "/dev/ttyUSB0"
    baudrate: Annotated[int, Range(1200, 115200, "baud")] = 19200
    parity: Literal["N", "E", "O"] = "E"  # RTU parity; the Modbus serial spec's default is even
    unit_id: Annotated[int, Range(0, 247)] = 1
    heartbeat_timeout_s: Annotated[float, Range(0.2, 60.0, "s")] = 3.0  # a PLC beats every 0.1 to 1 s
    # Modbus TCP clients accepted: IP addresses or CIDR networks (empty: any)
    allowed_clients: Annotated[tuple[Annotated[str, Check(_ip_network_problem)], ...], _at_most(64, "entries")] = ()


@dataclass(frozen=True)
class RobotConfig:
    """The ABB controller's socket server (or its twin)."""

    driver: Literal["abb", "sim"] = "sim"
    host: str = "127.0.0.1"
    port: Port = 1025
    connect_timeout_s: Timeout = 5.0
    reply_timeout_s: Timeout = 2.0
    move_timeout_s: Annotated[float, Range(1.0, 3600.0, "s")] = 120.0
    speed_mm_s: TcpSpeed = 500.0
    # The ready posture: arm up and back, flange pointing down and forward, clear of the mesh stand.
    home_joints_deg: Annotated[tuple[float, float, float, float, float, float], Check(_joint_limits_problem)] = (
        0.0,
        -30.0,
        30.0,
        0.0,
        60.0,
        0.0,
    )


DEFAULT_POST_SIZE_M = (0.12, 0.12)  # an eye_to_hand camera's post, x and y
MAX_TARGET_OFFSET_M = 0.5  # nominal_target_in_tcp from the flange at most: `cellctl calibrate`'s --max-offset


@dataclass(frozen=True)
class CameraConfig:
    """One Helios on the flange (eye_in_hand) or fixed in the cell (eye_to_hand)."""

    name: str
    driver: Literal["aravis", "sim"] = "sim"
    address: str | None = None  # serial number, GigE Vision device id or IP address
    mount: Literal["eye_in_hand", "eye_to_hand"] = "eye_in_hand"
    nominal_camera_in_tcp: PoseConfig = field(default_factory=PoseConfig)
    # eye_to_hand: where the camera stands in the base frame before calibration (the calibration replaces it)
    nominal_camera_in_base: PoseConfig | None = None
    # eye_to_hand: the calibration target's centre on the flange for this camera's calibrate step (z along
    # its normal, away from the camera): by default on the flange face, 5 cm out, printed side outward
    nominal_target_in_tcp: PoseConfig = field(
        default_factory=lambda: PoseConfig((0.0, 0.0, 0.05), (0.0, 1.0, 0.0, 0.0))
    )
    # eye_to_hand: the post that holds it, in the collision model as a vertical box of this cross-section
    # (x, y in the base frame) from the floor (base z = 0) up to the camera's body (a 0.12 m box about it);
    # null: no post (a camera hung from above or from a wall: list what holds it in obstacles)
    post_size_m: tuple[BoxSize, BoxSize] | None = DEFAULT_POST_SIZE_M
    frames_averaged: Annotated[int, Range(1, 256)] = 10
    exposure_us: Annotated[float, Range(1.0, 100_000.0, "us")] = 1000.0
    timeout_s: Timeout = 3.0
    # The lens's optics (`cellctl optics`' keys, into every capture's camera.json). null: what the calibrate
    # recipe measured (calibration/CAM.json "optics"; before that none: no stray light removed, the default
    # lens core and halo); a value overrides the measured one.
    stray_share: Annotated[float, Range(0.0, 0.5, open_high=True)] | None = None
    psf_sigma_px: Annotated[float, Range(0.05, 3.0, "px")] | None = None  # the lens core's Gaussian sigma
    halo_sigma_px: Annotated[float, Range(1.0, 200.0, "px")] | None = None  # the stray-light halo's sigma
    # Scan3dOperatingMode, the device's own entry name (e.g. Distance5000mmMultiFreq on a Helios2,
    # Distance6000mm on a Helios); null: the least noisy mode whose range reaches backdrop_m + range_margin_m
    operating_mode: str | None = None
    # the farthest surface the camera sees while scanning (the wall behind the mesh)
    backdrop_m: Annotated[float, Range(0.1, 50.0, "m")] = 3.6
    range_margin_m: Annotated[float, Range(0.0, 10.0, "m")] = 0.5
    # the on-board filters (null leaves the device's own setting); defaults from bench/bench_camera_filters.py
    confidence_threshold: bool | None = True
    confidence_min: Annotated[int, Range(0, 65535)] | None = None  # Scan3dConfidenceThresholdMin, intensity counts
    spatial_filter: bool | None = False
    flying_pixels: bool | None = False
    flying_pixels_threshold_mm: Annotated[int, Range(0, 65535)] | None = None
    # the paper's warm-up advice: before scanning, wait until the camera's temperature changes by less
    # than this per minute (null: no check), reading it every warmup_sample_s, failing after warmup_timeout_s
    warmup_max_rate_c_per_min: Annotated[float, Range(0.0, 100.0, "degC/min", open_low=True)] | None = None
    warmup_sample_s: Annotated[float, Range(0.1, 600.0, "s")] = 10.0
    warmup_timeout_s: Annotated[float, Range(1.0, 7200.0, "s")] = 1800.0

    def __post_init__(self) -> None:
        if self.mount == "eye_to_hand" and self.nominal_camera_in_base is None:
            raise ValueError(f"camera {self.name} is eye_to_hand: nominal_camera_in_base (where it stands) is needed")
        if self.mount == "eye_to_hand" and self.nominal_camera_in_tcp != PoseConfig():
            raise ValueError(
                f"camera {self.name}: nominal_camera_in_tcp is for eye_in_hand cameras (on the flange); "
                "this one is eye_to_hand (nominal_camera_in_base places it)"
            )
        if self.mount == "eye_in_hand" and self.post_size_m != DEFAULT_POST_SIZE_M:
            raise ValueError(
                f"camera {self.name}: post_size_m is for eye_to_hand cameras (the post of a fixed camera); "
                "this one is eye_in_hand"
            )
        offset = math.dist(self.nominal_target_in_tcp.pos_m, (0.0, 0.0, 0.0))
        if offset > MAX_TARGET_OFFSET_M:
            raise ValueError(
                f"camera {self.name}: nominal_target_in_tcp.pos_m must be within {MAX_TARGET_OFFSET_M:g} m of the "
                f"flange (`cellctl calibrate --max-offset`'s default), got {offset:.3g} m"
            )

    @property
    def farthest_m(self) -> float:
        """The distance the operating mode's unambiguous range must reach."""
        return self.backdrop_m + self.range_margin_m


@dataclass(frozen=True)
class MeshConfig:
    """The rebar mesh as designed."""

    pitch_m: Annotated[float, Range(0.01, 0.5, "m")] = 0.08
    bar_diameter_m: Annotated[float, Range(0.001, 0.05, "m")] = 0.004
    # the work area: where the stand holds the mesh's centre (z along its normal, away from the robot);
    # the demo's coarse scan and the calibrate / sphere-validation recipes' targets are placed around it
    work_area_in_base: PoseConfig = field(default_factory=lambda: PoseConfig((1.47, 0.0, 1.1), (0.5, -0.5, 0.5, -0.5)))


@dataclass(frozen=True)
class ScanConfig:
    # beside the config file, else the one shipped with cellctl (config/poses/)
    coarse_poses: Annotated[str, ConfigFile("pose set", read_pose_set)] = "poses/coarse.yaml"
    refined_standoff_m: Annotated[float, Range(0.15, 2.0, "m")] = 0.4
    refined_overlap: Annotated[float, Range(0.0, 0.9)] = 0.3
    fusion_radius_m: Annotated[float, Range(0.0005, 0.1, "m")] = 0.005
    min_neighbours: Annotated[int, Range(0, 8)] = 2  # of a grid point's 8 lattice neighbours


ToolOffset = Annotated[float, Range(-2.0, 2.0, "m")]  # a point of a tool, from the flange


@dataclass(frozen=True)
class SprayConfig:
    standoff_m: Annotated[float, Range(0.05, 1.0, "m")] = 0.2
    layer_thickness_m: Annotated[float, Range(0.001, 0.3, "m")] = 0.03
    # A holder angled 30 degrees about y keeps the wrist away from its singularity along a pass.
    nozzle_in_tcp: PoseConfig = field(
        default_factory=lambda: PoseConfig((0.125, 0.0, 0.3665), (0.9659258, 0.0, 0.2588190, 0.0))
    )
    # a shotcrete jet's footprint is centimetres wide; the planner's sample counts grow as 1 / sigma
    footprint_sigma_m: Annotated[float, Range(0.01, 0.5, "m")] = 0.04
    pass_overlap: Annotated[float, Range(0.0, 0.95)] = 0.5
    flow_m3_s: Annotated[float, Range(1e-6, 0.01, "m^3/s")] = 0.0001  # a shotcrete pump: at most ~36 m^3/h
    clearance_m: Annotated[float, Range(0.0, 1.0, "m")] = 0.05
    subtract_rebar_volume: bool = True
    overspray_sigmas: Annotated[float, Range(0.0, 10.0)] = 2.5  # passes run this many sigmas past every edge
    approach_m: Annotated[float, Range(0.0, 1.0, "m")] = 0.15  # approach and retract along the spray axis
    travel_speed_mm_s: TcpSpeed = 250.0  # TCP speed of moves with the spray off
    # the nozzle tool's load (RAPID tooldata tload, LOAD): mass and centre of gravity in tool0; set the real
    # tool's (the controller's dynamic model, speeds and collision detection depend on it)
    nozzle_mass_kg: Annotated[float, Range(0.1, 60.0, "kg")] = 12.0  # the IRB 4600-60 carries 60 kg
    nozzle_cog_m: tuple[ToolOffset, ToolOffset, ToolOffset] = (0.06, 0.0, 0.18)


@dataclass(frozen=True)
class ObstacleConfig:
    """A fixed object of the cell, as an oriented box in the robot base frame."""

    name: str
    center_m: tuple[Metres, Metres, Metres]
    size_m: tuple[BoxSize, BoxSize, BoxSize]
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _check_unit_quaternion(self.quat_wxyz)


@dataclass(frozen=True)
class SessionsConfig:
    dir: str = "/var/lib/cellctl/sessions"


@dataclass(frozen=True)
class RerunConfig:
    serve: bool = False
    connect: str | None = None  # e.g. rerun+http://127.0.0.1:9876/proxy
    web_port: Port = 9090
    bind: str = "127.0.0.1"  # where serve listens (0.0.0.0 for a viewer on another machine)
    grpc_port: Port = 9876


@dataclass(frozen=True)
class SimConfig:
    """The simulated world behind the twins."""

    scene: str = "mesh_planar"
    seed: Annotated[int, Range(0, 2**32 - 1)] = 1  # numpy's seeds are non-negative
    robot_noise_mm: Annotated[float, Range(0.0, 5.0, "mm")] = 0.03  # an IRB 4600 repeats within 0.05 mm
    time_scale: Annotated[float, Range(0.0, 100.0)] = 0.0  # 1 = robot moves take real time, 0 = instantaneous


@dataclass(frozen=True)
class CellConfig:
    name: str = "cell"
    plc: PlcConfig = field(default_factory=PlcConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    cameras: tuple[CameraConfig, ...] = (CameraConfig("cam0"),)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    scan: ScanConfig = field(default_factory=ScanConfig)
    spray: SprayConfig = field(default_factory=SprayConfig)
    obstacles: Annotated[tuple[ObstacleConfig, ...], _at_most(200, "obstacles")] = ()
    sessions: SessionsConfig = field(default_factory=SessionsConfig)
    rerun: RerunConfig = field(default_factory=RerunConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    config_dir: str = "."

    def __post_init__(self) -> None:
        if not 1 <= len(self.cameras) <= 4:
            raise ValueError(f"the cell has 1 to 4 cameras, got {len(self.cameras)}")
        names = [camera.name for camera in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")

    def resolve(self, path: str) -> Path:
        """A path from the config: absolute as it is; relative, beside the config file, else in the
        config/ shipped with cellctl when it is there (a cell.yaml copied alone still finds the pose sets)."""
        candidate = Path(path).expanduser()
        if candidate.is_absolute():
            return candidate
        beside = Path(self.config_dir) / candidate
        shipped = SHIPPED_CONFIG_DIR / candidate
        return shipped if not beside.exists() and shipped.exists() else beside

    def camera(self, name: str) -> CameraConfig:
        for camera in self.cameras:
            if camera.name == name:
                return camera
        raise ConfigError(f"no camera named {name!r} in the config (have {[c.name for c in self.cameras]})")


# ---------------------------------------------------------------- loading


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> CellConfig:
    """Read, override and validate a cell config; ConfigError names file, field and expectation."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    raw = read_yaml(path)
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    raw.setdefault("config_dir", str(path.resolve().parent))
    if not overrides:
        return check_files(build(CellConfig, raw, str(path), ""), path)
    build(CellConfig, copy.deepcopy(raw), str(path), "")  # the file's own mistakes name the file
    file_raw = copy.deepcopy(raw)
    for override in overrides:
        apply_override(raw, override, path)
    try:
        config = build(CellConfig, raw, str(path), "")
    except ConfigError as error:
        raise _blame_override(file_raw, overrides, path) or error from None
    return check_files(config, path, overrides)


def check_files(config: CellConfig, source: Path, overrides: list[str] | tuple[str, ...] = ()) -> CellConfig:
    """Read every file the config names (fields marked ConfigFile); ConfigError names the file or the
    --set that named it, the field and where it was looked for. Returns the config."""
    from cellctl.errors import FormatError

    for where, value, marker in _marked_fields(config, ""):
        setting = [o for o in overrides if o.partition("=")[0].strip() == where]
        source_name = f"--set {setting[-1]} (in {source})" if setting else str(source)
        path = config.resolve(value)
        if not path.is_file():
            shipped = "" if Path(value).is_absolute() else f" nor shipped with cellctl ({SHIPPED_CONFIG_DIR / value})"
            raise ConfigError(f"{source_name}: {where}: no {marker.what} {path}{shipped}")
        try:
            marker.reader(path)
        except FormatError as error:
            raise ConfigError(f"{source_name}: {where}: {error}") from None
    return config


def _marked_fields(node: Any, where: str) -> list[tuple[str, str, ConfigFile]]:
    """(dotted field, value, marker) of every ConfigFile field under a config dataclass."""
    found = []
    if isinstance(node, tuple):
        for index, item in enumerate(node):
            found += _marked_fields(item, f"{where}[{index}]")
    elif dataclasses.is_dataclass(node) and not isinstance(node, type):
        hints = typing.get_type_hints(type(node), include_extras=True)
        for spec in dataclasses.fields(node):
            dotted = f"{where}.{spec.name}" if where else spec.name
            value = getattr(node, spec.name)
            markers = [m for m in getattr(hints[spec.name], "__metadata__", ()) if isinstance(m, ConfigFile)]
            if markers and isinstance(value, str):
                found.append((dotted, value, markers[0]))
            else:
                found += _marked_fields(value, dotted)
    return found


def _blame_override(raw: dict[str, Any], overrides: list[str] | tuple[str, ...], path: Path) -> ConfigError | None:
    """The error of the first --set after which the config no longer validates, naming that --set."""
    for override in overrides:
        apply_override(raw, override, path)
        try:
            build(CellConfig, copy.deepcopy(raw), f"--set {override} (in {path})", "")
        except ConfigError as error:
            return error
    return None


@functools.cache
def _unique_key_loader() -> type[Any]:
    """yaml.SafeLoader refusing a mapping that gives one key twice (safe_load keeps the last silently)."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):  # type: ignore[misc]  # (yaml has no type hints)
        def construct_mapping(self, node: Any, deep: bool = False) -> dict[Any, Any]:
            seen: set[Any] = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=deep)
                if isinstance(key, str | int | float | bool):
                    if key in seen:
                        raise yaml.constructor.ConstructorError(
                            None, None, f"key {key!r} given twice", key_node.start_mark
                        )
                    seen.add(key)
            return cast(dict[Any, Any], super().construct_mapping(node, deep=deep))

    return UniqueKeyLoader


def read_yaml(path: Path) -> Any:
    import yaml

    try:
        if path.is_file() and path.stat().st_size > CONFIG_MAX_BYTES:
            raise ConfigError(f"{path}: {path.stat().st_size} bytes is not a cell config (at most {CONFIG_MAX_BYTES})")
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except UnicodeDecodeError as error:
        raise ConfigError(f"{path}: not a YAML text file (byte {error.start} is not UTF-8)") from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot read: {error.strerror}") from None
    try:
        return yaml.load(text, Loader=_unique_key_loader())  # a SafeLoader
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{where}: {getattr(error, 'problem', error)}") from None


def apply_override(raw: dict[str, Any], override: str, source: Path | str) -> None:
    """Apply one `dotted.key=value` (value parsed as YAML) to the raw config mapping."""
    import yaml

    key, sep, text = override.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {override!r}: expected key=value, e.g. plc.port=1502")
    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        value = text
    node: Any = raw
    parts = key.strip().split(".")
    for depth, part in enumerate(parts[:-1]):
        if isinstance(node, list) and part.isdigit() and int(part) >= len(node):
            raise ConfigError(
                f"--set {key}: {'.'.join(parts[:depth])} has {len(node)} {'entry' if len(node) == 1 else 'entries'} "
                f"(0 to {len(node) - 1}), not {part}"
            )
        child = node[int(part)] if isinstance(node, list) and part.isdigit() else None
        if isinstance(node, dict):
            child = node.setdefault(part, {})
        if not isinstance(child, (dict, list)):
            raise ConfigError(f"--set {key}: {'.'.join(parts[: depth + 1])} is not a section")
        node = child
    last = parts[-1]
    if isinstance(node, list):
        if not last.isdigit() or int(last) >= len(node):
            raise ConfigError(f"--set {key}: {last} is not an index of that list")
        node[int(last)] = value
    else:
        node[last] = value


T = TypeVar("T")


def build(cls: type[T], data: Any, source: str, where: str) -> T:
    """Build a dataclass (or any supported type) from raw YAML data, checking every field."""
    return typing.cast(T, _convert(cls, data, source, where))


_EXPONENT_WITHOUT_POINT = re.compile(r"[-+]?[0-9]+[eE][-+]?[0-9]+")
_NOUNS = {bool: "boolean", int: "integer", float: "number", str: "string"}


def _describe(kind: Any) -> str:
    origin = typing.get_origin(kind)
    if origin is Annotated:
        return _describe(typing.get_args(kind)[0])
    if origin is Literal:
        return "one of " + ", ".join(repr(v) for v in typing.get_args(kind))
    if dataclasses.is_dataclass(kind):
        return "a mapping"
    if origin in (tuple, list):
        args = tuple(typing.get_args(a)[0] if typing.get_origin(a) is Annotated else a for a in typing.get_args(kind))
        if origin is tuple and args and args[-1] is not Ellipsis:
            return f"a list of {len(args)} {_NOUNS.get(args[0], 'item')}s"
        return f"a list of {_NOUNS.get(args[0], 'item')}s" if args else "a list"
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe(a) for a in typing.get_args(kind))
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(kind, str(kind))


def _fail(source: str, where: str, expected: str, value: Any) -> typing.NoReturn:
    raise ConfigError(f"{source}: {where or 'top level'} must be {expected}, got {value!r}")


def _convert(kind: Any, value: Any, source: str, where: str) -> Any:
    origin = typing.get_origin(kind)
    if origin is Annotated:  # a type with its bounds: convert, then check each Range / Check
        converted = _convert(typing.get_args(kind)[0], value, source, where)
        for bound in kind.__metadata__:
            expected = bound.problem(converted) if isinstance(bound, (Range, Check)) else None
            if expected is not None:  # a number as read (1e-9 written as YAML 1.1's string too)
                _fail(source, where, expected, converted if isinstance(converted, (int, float)) else value)
        return converted
    if dataclasses.is_dataclass(kind):
        return _convert_dataclass(kind, value, source, where)
    if origin is Literal:
        if value not in typing.get_args(kind):
            _fail(source, where, _describe(kind), value)
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(kind)
        if value is None and type(None) in args:
            return None
        mappings = [arg for arg in args if dataclasses.is_dataclass(arg)]
        if isinstance(value, dict) and len(mappings) == 1:  # a mapping: its own field's error, not "or null"
            return _convert(mappings[0], value, source, where)
        sequences = [arg for arg in args if typing.get_origin(arg) in (tuple, list)]
        if isinstance(value, (list, tuple)) and len(sequences) == 1:  # a list: its own items' error too
            return _convert(sequences[0], value, source, where)
        for arg in args:
            if arg is type(None):
                continue
            try:
                if typing.get_origin(arg) is not Annotated:
                    return _convert(arg, value, source, where)
                _convert(typing.get_args(arg)[0], value, source, where)
            except ConfigError:
                continue
            return _convert(arg, value, source, where)  # the type fits: a bound it breaks is the error
        _fail(source, where, _describe(kind), value)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            _fail(source, where, _describe(kind), value)
        args = typing.get_args(kind)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                _fail(source, where, _describe(kind), value)
            items = [_convert(a, v, source, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))]
        else:
            item_kind = args[0] if args else Any
            items = [_convert(item_kind, v, source, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if kind is bool:
        if not isinstance(value, bool):
            _fail(source, where, "true or false", value)
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(source, where, "an integer", value)
        return value
    if kind is float:
        if isinstance(value, str) and _EXPONENT_WITHOUT_POINT.fullmatch(value.strip()):
            value = float(value)  # YAML 1.2's 1e-9, which PyYAML (YAML 1.1) reads as a string
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            _fail(source, where, "a number", value)
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            _fail(source, where, "a string", value)
        return value
    return value


def _convert_dataclass(kind: Any, value: Any, source: str, where: str) -> Any:
    if value is None:
        value = {}
    if not isinstance(value, dict):
        _fail(source, where, "a mapping", value)
    hints = typing.get_type_hints(kind, include_extras=True)
    known = {f.name: f for f in dataclasses.fields(kind)}
    unknown = sorted(set(value) - set(known))
    if unknown:
        prefix = f"{where}." if where else ""
        raise ConfigError(
            f"{source}: unknown field '{prefix}{unknown[0]}' (expected one of {', '.join(sorted(known))})"
        )
    arguments = {}
    for name, spec in known.items():
        dotted = f"{where}.{name}" if where else name
        if name in value:
            arguments[name] = _convert(hints[name], value[name], source, dotted)
        elif spec.default is dataclasses.MISSING and spec.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{source}: missing field '{dotted}' ({_describe(hints[name])})")
    try:
        return kind(**arguments)
    except ValueError as error:
        raise ConfigError(f"{source}: {where or 'config'}: {error}") from None
