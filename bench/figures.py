"""The documentation's pictures, drawn from the project's own code and definitions (docs/figures/*.png).

    .venv/bin/python -m bench.figures [--out docs/figures] [--session DIR] [--only NAME ...]

- packml.png: the PackML state machine of cellctl/cell/packml.py (COMMAND_TRANSITIONS and
  SC_TRANSITIONS) with the State and Command numbers of drivers/plc/registers.py. Commands valid in
  many states (Stop, Abort) are drawn once from the box of the states they are valid in. Needs
  Graphviz's `dot` (`apt-get install -y graphviz`): only to regenerate the docs, not for make test.
- spray_coverage.png: the spray path planned on a demo session's refined surface with the session's
  config (cellctl.planning.spray_path), over a false-colour map of the planned layer relative to the
  target thickness (cellctl.planning.coverage.spray_coverage), in the sheet's (u, v) frame.
- cell.png: the simulated cell from the side and from above (orthographic): the robot's collision
  capsules (cellctl/planning/collision.py) posed by cellctl.kinematics at a refined scan pose of the
  session, the refined surface, the camera's view frustum and the obstacles of the config.
- rerun.png: the Rerun viewer (rerun-sdk's own binary) opening the session's recording under Xvfb,
  screenshotted with ImageMagick's `import`; needs `apt-get install -y xvfb imagemagick xdotool
  mesa-vulkan-drivers` (Mesa's lavapipe: Rerun's renderer needs float render targets that its GL
  backend lacks on llvmpipe); skipped with a message when a tool is missing.

Without --session the demo runs first (`cellctl demo` into a temporary folder, about 30 s; it uses
the camera twin's UDP port, so not while camera tests run). Drawing uses OpenCV only (matplotlib is
not a dependency of the project). None of these tools is needed by make test.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from drivers.plc.registers import State

FIGURES = ("packml", "spray", "cell", "rerun")
DEFAULT_OUT = Path(__file__).resolve().parent.parent / "docs" / "figures"


# ---------------------------------------------------------------- PackML


def packml_dot() -> str:
    """The PackML state machine as a Graphviz graph, from packml's two transition tables.

    Acting states (the daemon works, then signals state complete) are boxes, wait states ellipses;
    command edges are solid and labelled "Name (number)", state-complete edges dashed "SC". A
    command valid in more than three states is drawn once, from a cluster holding exactly its
    source states (clusters nest: every state that can Stop can also Abort).
    """
    from cellctl.cell import packml
    from drivers.plc.registers import Command, State

    sources: dict[Command, set[State]] = {}
    for (state, command), _ in packml.COMMAND_TRANSITIONS.items():
        sources.setdefault(command, set()).add(state)
    grouped = sorted(
        (c for c, s in sources.items() if len(s) > 3 and len({packml.next_state(x, c) for x in s}) == 1),
        key=lambda c: -len(sources[c]),
    )
    groups = [(c, frozenset(sources[c])) for c in grouped]
    for (_, outer), (_, inner) in zip(groups, groups[1:], strict=False):
        if not inner <= outer:
            raise SystemExit("figures: the grouped commands' source states do not nest; draw them one by one")

    def node(state: State) -> str:
        shape = (
            'box, style="rounded,filled", fillcolor="#dbe9f6"'
            if state in packml.ACTING_STATES
            else ('ellipse, style=filled, fillcolor="#fff2cc"')
        )
        return f'  {state.name} [label="{state.label}\\n{int(state.value)}", shape={shape}];'

    lines = [
        "digraph packml {",
        '  graph [rankdir=TB, fontname="DejaVu Sans", fontsize=12, nodesep=0.35, ranksep=0.45, compound=true,',
        '         label="PackML states (StateCurrent number) and commands (CntrlCmd number); '
        'boxes act and end in SC (state complete), ellipses wait", labelloc=b];',
        '  node [fontname="DejaVu Sans", fontsize=11, margin="0.12,0.04"];',
        '  edge [fontname="DejaVu Sans", fontsize=10];',
    ]
    outside = set(State) - (groups[0][1] if groups else frozenset())
    lines += [node(state) for state in sorted(outside)]
    for index, (command, members) in enumerate(groups):
        inner = groups[index + 1][1] if index + 1 < len(groups) else frozenset()
        lines.append(f"  subgraph cluster_{command.name.lower()} {{")
        lines.append(
            f'    label="{command.label} ({int(command.value)}) is valid in the states in this box"; labeljust=l; '
            'style="rounded,dashed"; color="#888888"; fontsize=10;'
        )
        lines += [node(state) for state in sorted(members - inner)]
    lines += ["  }"] * len(groups)
    grouped_set = set(grouped)
    rank = _depths(packml.StateMachine().state)

    def edge_options(source: State, target: State) -> str:
        # Edges back towards the initial state do not rank the layout (it then reads top to bottom).
        return ", constraint=false" if rank[target] <= rank[source] else ""

    for (state, command), target in packml.COMMAND_TRANSITIONS.items():
        if command in grouped_set:
            continue
        label = f"{command.label} ({int(command.value)})"
        lines.append(f'  {state.name} -> {target.name} [label="{label}"{edge_options(state, target)}];')
    for state, target in packml.SC_TRANSITIONS.items():
        lines.append(
            f'  {state.name} -> {target.name} [label="SC", style=dashed, color="#555555"{edge_options(state, target)}];'
        )
    for command, members in groups:
        common = packml.next_state(next(iter(members)), command)
        assert common is not None
        tail = sorted(members)[0]
        lines.append(
            f"  {tail.name} -> {common.name} [ltail=cluster_{command.name.lower()}, "
            f'label="{command.label} ({int(command.value)})", color="#b04040", fontcolor="#b04040", penwidth=1.5];'
        )
    lines.append("}")
    return "\n".join(lines) + "\n"


def _depths(initial: State) -> dict[State, int]:
    """Breadth-first distance of every state from the initial one over packml's transitions."""
    from cellctl.cell import packml

    edges: dict[State, set[State]] = {}
    for (state, _), target in packml.COMMAND_TRANSITIONS.items():
        edges.setdefault(state, set()).add(target)
    for state, target in packml.SC_TRANSITIONS.items():
        edges.setdefault(state, set()).add(target)
    depth = {initial: 0}
    frontier = [initial]
    while frontier:
        following = []
        for state in frontier:
            for target in sorted(edges.get(state, set())):
                if target not in depth:
                    depth[target] = depth[state] + 1
                    following.append(target)
        frontier = following
    return depth


def packml_png(out: Path) -> Path:
    dot = shutil.which("dot")
    if dot is None:
        raise SystemExit("figures: packml needs Graphviz's dot (apt-get install -y graphviz)")
    png = subprocess.run([dot, "-Tpng", "-Gdpi=90"], input=packml_dot().encode(), capture_output=True, check=True)
    return _write_bytes(out / "packml.png", png.stdout)


# ---------------------------------------------------------------- drawing helpers (OpenCV)

FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX
INK = (40, 40, 40)
GREY = (150, 150, 150)


def _text(
    image: Any,
    text: str,
    org: tuple[float, float],
    scale: float = 0.45,
    colour: Any = INK,
    anchor: str = "left",
    thickness: int = 1,
    backdrop: bool = False,
) -> None:
    """Text at org (pixels); anchor left, centre or right of the baseline; backdrop: on a white box."""
    import cv2

    (width, height), _ = cv2.getTextSize(text, FONT, scale, thickness)
    # Left edge of the text, kept inside the image.
    x = min(max(org[0] - {"left": 0, "centre": width / 2, "right": width}[anchor], 3), image.shape[1] - width - 3)
    if backdrop:
        x0, y0 = int(round(x)), int(round(org[1]))
        cv2.rectangle(image, (x0 - 2, y0 - height - 3), (x0 + width + 2, y0 + 4), (255, 255, 255), -1)
    cv2.putText(image, text, (int(round(x)), int(round(org[1]))), FONT, scale, colour, thickness, cv2.LINE_AA)


def _dashed(image: Any, a: Any, b: Any, colour: Any, dash_px: float = 6.0, thickness: int = 1) -> None:
    import cv2
    import numpy as np

    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    steps = max(1, int(length / dash_px))
    for k in range(0, steps, 2):
        p = a + (b - a) * k / steps
        q = a + (b - a) * min(k + 1, steps) / steps
        cv2.line(image, _px(p), _px(q), colour, thickness, cv2.LINE_AA)


def _px(point: Any) -> tuple[int, int]:
    return int(round(float(point[0]))), int(round(float(point[1])))


def _write_png(path: Path, image: Any) -> Path:
    """Write a PNG atomically (a temporary name beside it, then renamed)."""
    import cv2

    ok, data = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise SystemExit(f"figures: cannot encode {path.name}")
    return _write_bytes(path, data.tobytes())


def _write_bytes(path: Path, data: bytes) -> Path:
    """Write a file atomically (the project's one atomic writer)."""
    from cellctl.formats import atomic_write_bytes

    return atomic_write_bytes(path, data)


def _diverging(deviation: Any, limit: float, bands: int = 10) -> Any:
    """Layer / target - 1 to BGR in `bands` steps: blue below the target, white at it, red above."""
    import numpy as np

    x = np.clip(np.asarray(deviation, float) / limit, -1.0, 1.0)
    x = (np.floor((x + 1.0) / 2.0 * bands).clip(0, bands - 1) + 0.5) / bands * 2.0 - 1.0  # band centres
    blue, red = np.array([180.0, 90.0, 30.0]), np.array([40.0, 50.0, 200.0])  # BGR
    white = np.array([250.0, 250.0, 250.0])
    t = np.abs(x)[..., None]
    colour = np.where(x[..., None] < 0, white + (blue - white) * t, white + (red - white) * t)
    return colour.astype(np.uint8)


# ---------------------------------------------------------------- session


def demo_session(workdir: Path) -> Path:
    """Run `cellctl demo --out workdir/demo` and return its session folder."""
    out = workdir / "demo"
    print("figures: running the demo (about 30 s) ...", file=sys.stderr, flush=True)
    done = subprocess.run([sys.executable, "-m", "cellctl.cli", "demo", "--out", str(out)], check=False)
    if done.returncode != 0:
        raise SystemExit(f"figures: the demo failed (exit {done.returncode}); pass --session with an earlier demo's")
    return session_folder(out)


def session_folder(path: Path) -> Path:
    """A session folder: path itself (it holds session.json), or the newest session of a demo's --out."""
    if (path / "session.json").is_file():
        return path
    found = sorted((path / "sessions").glob("[0-9]*/session.json"), key=lambda p: int(p.parent.name.split("-")[0]))
    if not found:
        raise SystemExit(f"figures: {path}: no session.json there nor under sessions/ (expected a demo session)")
    return found[-1].parent


# ---------------------------------------------------------------- spray raster and coverage


def spray_png(session: Path, out: Path) -> Path:
    """The spray path over the planned layer / target, in the sheet's frame seen from the robot."""
    import cv2
    import numpy as np
    import open3d as o3d
    from scipy.interpolate import griddata
    from scipy.spatial import cKDTree

    from cellctl.cell.replay import session_config
    from cellctl.formats import read_surface
    from cellctl.planning.collision import CollisionModel
    from cellctl.planning.coverage import spray_coverage
    from cellctl.planning.spray_path import plan_spray_path

    config = session_config(session)
    surface = read_surface(session / "surface_refined.ply")
    path = plan_spray_path(surface, config.spray, CollisionModel.from_config(config))
    coverage = spray_coverage(surface, path, config.spray)
    frame = path.frame
    assert frame is not None

    # Where each pose's jet meets the surface (or, past an edge, the standoff along it: coverage's rule).
    tips = np.array([p.nozzle_in_base[:3, 3] for p in path.poses])
    axes = np.array([p.nozzle_in_base[:3, 2] for p in path.poses])
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(  # (Open3D's stubs leave out Tensor's default dtype and device)
        o3d.core.Tensor(np.asarray(surface.vertices, np.float32)),  # type: ignore[call-overload]
        o3d.core.Tensor(np.asarray(surface.triangles, np.uint32)),  # type: ignore[call-overload]
    )
    rays = o3d.core.Tensor(np.hstack([tips, axes]).astype(np.float32))  # type: ignore[call-overload]
    hit = scene.cast_rays(rays)["t_hit"].numpy().astype(float)
    aim = tips + np.where(np.isfinite(hit), hit, path.standoff_m)[:, None] * axes
    aim_uv = frame.to_local(aim)[:, :2]
    sample_uv = frame.to_local(coverage.points)[:, :2]
    deviation = coverage.thickness_m / coverage.target_m - 1.0

    # Layout: the map (u right, v up as seen from the robot), a colour bar on the right, a title above.
    pad = np.array([0.1, 0.05])  # room for the pass numbers at the ends of the passes
    low = np.minimum(aim_uv.min(0), sample_uv.min(0)) - pad
    high = np.maximum(aim_uv.max(0), sample_uv.max(0)) + pad
    metre_px = 900.0 / float(high[0] - low[0])
    left, top, bar_w = 70, 62, 18
    map_w, map_h = int(round((high[0] - low[0]) * metre_px)), int(round((high[1] - low[1]) * metre_px))
    image = np.full((top + map_h + 60, left + map_w + 150, 3), 255, np.uint8)

    def to_px(uv: Any) -> Any:
        uv = np.asarray(uv, float)
        return np.stack([left + (uv[..., 0] - low[0]) * metre_px, top + (high[1] - uv[..., 1]) * metre_px], -1)

    cols, rows = np.meshgrid(np.arange(map_w) + 0.5, np.arange(map_h) + 0.5)
    grid = np.stack([low[0] + cols / metre_px, high[1] - rows / metre_px], -1)
    values = griddata(sample_uv, deviation, grid.reshape(-1, 2), method="linear").reshape(map_h, map_w)
    near = cKDTree(sample_uv).query(grid.reshape(-1, 2), distance_upper_bound=0.03)[0].reshape(map_h, map_w)
    on_surface = np.isfinite(values) & np.isfinite(near)
    largest = float(np.abs(deviation).max())
    limit = next((x for x in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0) if x >= largest), 1.0)
    tile = np.full((map_h, map_w, 3), 235, np.uint8)
    tile[on_surface] = _diverging(values[on_surface], limit)
    image[top : top + map_h, left : left + map_w] = tile
    cv2.rectangle(image, (left, top), (left + map_w - 1, top + map_h - 1), GREY, 1)

    # The path: spraying moves solid (with the direction at each pass's middle), the others dashed.
    points = to_px(aim_uv)
    first_of_pass: dict[int, int] = {}
    for i in range(1, len(path.poses)):
        pose = path.poses[i]
        if pose.spray_on:
            cv2.line(image, _px(points[i - 1]), _px(points[i]), INK, 2, cv2.LINE_AA)
            first_of_pass.setdefault(pose.pass_index, i - 1)
        else:
            _dashed(image, points[i - 1], points[i], (120, 120, 120))
    for k, start in first_of_pass.items():
        members = [i for i, p in enumerate(path.poses) if p.pass_index == k and p.spray_on]
        middle = members[len(members) // 2]
        heading = points[middle] - points[middle - 1]
        heading = heading / max(float(np.linalg.norm(heading)), 1e-9) * 16.0
        tip = (points[middle - 1] + points[middle]) / 2 + heading / 2
        cv2.arrowedLine(image, _px(tip - heading), _px(tip), INK, 2, cv2.LINE_AA, tipLength=0.7)
        _text(
            image,
            str(k + 1),
            points[start] + np.array([-8 if points[members[-1], 0] > points[start, 0] else 8, 4]),
            0.4,
            INK,
            "right" if points[members[-1], 0] > points[start, 0] else "left",
        )

    # Axes in metres of the sheet's frame, the colour bar, the title.
    for u in np.arange(np.ceil(low[0] / 0.5) * 0.5, high[0], 0.5):
        x = to_px([u, low[1]])[0]
        cv2.line(image, _px((x, top + map_h)), _px((x, top + map_h + 5)), INK, 1)
        _text(image, f"{u:+.1f}", (x, top + map_h + 20), 0.4, INK, "centre")
    for v in np.arange(np.ceil(low[1] / 0.25) * 0.25, high[1], 0.25):
        y = to_px([low[0], v])[1]
        cv2.line(image, _px((left - 5, y)), _px((left, y)), INK, 1)
        _text(image, f"{v:+.2f}", (left - 8, y + 4), 0.4, INK, "right")
    _text(
        image, "u (m), along the passes; seen from the robot", (left + map_w / 2, top + map_h + 42), 0.45, INK, "centre"
    )
    _text(image, "v (m)", (left - 8, top - 8), 0.45, INK, "right")
    bar_x = left + map_w + 30
    ramp = np.linspace(limit, -limit, map_h)
    image[top : top + map_h, bar_x : bar_x + bar_w] = _diverging(ramp, limit)[:, None, :]
    cv2.rectangle(image, (bar_x, top), (bar_x + bar_w - 1, top + map_h - 1), GREY, 1)
    for value in np.linspace(-limit, limit, 5):
        y = top + (limit - value) / (2 * limit) * (map_h - 1)
        _text(image, f"{value * 100:+.1f} %", (bar_x + bar_w + 6, y + 4), 0.4)
    _text(image, "layer vs", (bar_x - 4, top - 36), 0.4)
    _text(image, f"{coverage.target_m * 1000:.0f} mm target", (bar_x - 4, top - 20), 0.4)
    summary = coverage.summary()
    _text(
        image,
        f"Spray path: {len(path.poses)} poses, {path.n_passes} passes {path.pass_spacing_m * 1000:.0f} mm apart "
        f"at {path.surface_speed_m_s * 1000:.0f} mm/s (solid: spraying, numbers: pass order; dashed: moves with "
        "the spray off)",
        (left, 20),
        0.45,
    )
    _text(
        image,
        f"Planned layer (coverage model) on the demo's refined surface, {surface.area_m2:.2f} m^2: "
        f"{summary['covered_fraction'] * 100:.1f} % within +-{coverage.tolerance * 100:.0f} % of the target, "
        f"CV {summary['thickness_cv'] * 100:.1f} %",
        (left, 42),
        0.45,
    )
    return _write_png(out / "spray_coverage.png", image)


# ---------------------------------------------------------------- the cell


def cell_png(session: Path, out: Path) -> Path:
    """The cell from the side and from above: capsules at a scan pose, mesh, frustum, obstacles."""
    import cv2
    import numpy as np

    from cellctl import kinematics
    from cellctl.cell.replay import session_config
    from cellctl.formats import read_camera, read_camera_in_tcp, read_capture_pose, read_surface
    from cellctl.planning.collision import CollisionModel

    config = session_config(session)
    model = CollisionModel.from_config(config)
    surface = read_surface(session / "surface_refined.ply")
    captures = sorted(p for p in (session / "captures" / "refined").iterdir() if (p / "pose.json").is_file())
    if not captures:
        raise SystemExit(f"figures: {session}: no refined captures (captures/refined/*/pose.json)")
    capture = captures[len(captures) // 2]
    pose = read_capture_pose(capture / "pose.json")
    joints = kinematics.ik_nearest(pose.tcp_in_base, kinematics.READY_JOINTS_RAD)
    if joints is None:
        raise SystemExit(f"figures: {capture}: the TCP pose is out of reach of the robot model")
    camera = read_camera(capture / "camera.json", need_depth=False)
    calibration = session / "calibration" / f"{pose.camera}.json"
    if calibration.is_file():
        camera_in_tcp = read_camera_in_tcp(calibration)
    else:
        camera_in_tcp = config.camera(pose.camera).nominal_camera_in_tcp.matrix
    camera_in_base = pose.tcp_in_base @ camera_in_tcp

    frames = kinematics.link_frames(joints)
    capsules = []  # (name, (2, 3) axis ends in the base frame, radius, on the flange)
    for capsule in model.capsules:
        link = frames[capsule.frame]
        segment = np.array([link[:3, :3] @ np.asarray(point) + link[:3, 3] for point in (capsule.start, capsule.end)])
        capsules.append((capsule.name, segment, capsule.radius_m, capsule.frame == len(frames) - 1))
    corners = []
    for box in model.boxes:
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        local = signs * box.half_size_m
        corners.append((box.name, local @ box.box_in_base[:3, :3].T + box.box_in_base[:3, 3]))
    depth = config.scan.refined_standoff_m
    w, h = camera.width, camera.height
    image_corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
    rays = (
        np.column_stack(
            [(image_corners[:, 0] - camera.cx) / camera.fx, (image_corners[:, 1] - camera.cy) / camera.fy, np.ones(4)]
        )
        * depth
    )
    frustum = rays @ camera_in_base[:3, :3].T + camera_in_base[:3, 3]
    apex = camera_in_base[:3, 3]
    vertices = np.asarray(surface.vertices, float)
    triangles = np.asarray(surface.triangles, int)

    # Framing: the robot, the mesh, the frustum and every obstacle's centre (big boxes are clipped).
    extent = np.vstack(
        [c[1] for c in capsules] + [vertices, frustum] + [b.box_in_base[:3, 3][None] for b in model.boxes]
    )
    low, high = extent.min(0) - 0.4, extent.max(0) + 0.4
    metre_px = 150.0
    views = (("side view (from -y)", 0, 2, 1, +1), ("top view", 0, 1, 2, -1))
    panels = []
    for title, horizontal, vertical, depth_axis, far_sign in views:
        width = int((high[horizontal] - low[horizontal]) * metre_px)
        height = int((high[vertical] - low[vertical]) * metre_px)
        pad_l, pad_t, pad_b = 55, 40, 45
        panel = np.full((pad_t + height + pad_b, pad_l + width + 15, 3), 255, np.uint8)
        canvas = panel[pad_t : pad_t + height, pad_l : pad_l + width]

        def project(points: Any, h_axis: int = horizontal, v_axis: int = vertical) -> Any:
            points = np.asarray(points, float)
            return np.stack(
                [(points[..., h_axis] - low[h_axis]) * metre_px, (high[v_axis] - points[..., v_axis]) * metre_px], -1
            )

        items: list[tuple[float, Any]] = []  # (depth, draw function): far ones first

        def key(points: Any, axis: int = depth_axis, sign: int = far_sign) -> float:
            return -sign * float(np.mean(np.asarray(points)[..., axis]))

        for name, points in corners:

            def draw_box(target: Any, points: Any = points, name: str = name) -> None:
                hull = cv2.convexHull(project(points).astype(np.float32)).astype(np.int32)
                fill = (205, 200, 195) if name != "floor" else (236, 236, 236)
                cv2.fillConvexPoly(target, hull, fill, cv2.LINE_AA)
                cv2.polylines(target, [hull], True, (120, 115, 110), 1, cv2.LINE_AA)

            items.append((key(points), draw_box))

        def draw_surface(target: Any) -> None:
            polygons = project(vertices[triangles]).astype(np.int32)
            cv2.fillPoly(target, list(polygons), (200, 170, 90), cv2.LINE_AA)
            outline = project(vertices[triangles[:: max(1, len(triangles) // 400)]]).astype(np.int32)
            cv2.polylines(target, list(outline), True, (160, 120, 40), 1, cv2.LINE_AA)

        items.append((key(vertices), draw_surface))

        capsule_keys = [key(c[1]) for c in capsules]
        nearest_far, nearest_near = min(capsule_keys), max(capsule_keys)
        for _, ends, radius, tool in capsules:
            near = (key(ends) - nearest_far) / max(nearest_near - nearest_far, 1e-9)  # 0 farthest, 1 nearest

            def draw_capsule(
                target: Any, ends: Any = ends, radius: float = radius, tool: bool = tool, near: float = near
            ) -> None:
                a, b = project(ends)
                r = max(1, int(round(radius * metre_px)))
                # BGR: the robot orange, tools grey; farther capsules darker, so that overlapping links part.
                base = np.array((70, 130, 235) if not tool else (120, 120, 120), float)
                fill = tuple(int(c) for c in base * (0.72 + 0.28 * near))
                cv2.line(target, _px(a), _px(b), fill, 2 * r, cv2.LINE_AA)
                for end in (a, b):
                    cv2.circle(target, _px(end), r, fill, -1, cv2.LINE_AA)

            items.append((key(ends), draw_capsule))

        def draw_frustum(target: Any) -> None:
            ring = project(frustum)
            for corner in ring:
                cv2.line(target, _px(project(apex)), _px(corner), (40, 160, 40), 1, cv2.LINE_AA)
            cv2.polylines(target, [ring.astype(np.int32)], True, (40, 160, 40), 2, cv2.LINE_AA)

        items.append((float("inf"), draw_frustum))

        for _, draw in sorted(items, key=lambda item: item[0]):
            draw(canvas)
        # Labels over everything: obstacles at their centres, the robot, the camera, the mesh.
        label = (90, 85, 80)
        placed: dict[tuple[int, int], list[str]] = {}
        for name, points in corners:
            hull = project(points)
            (text_w, _), _ = cv2.getTextSize(name, FONT, 0.38, 1)
            inside = text_w < 0.9 * float(np.ptp(hull[:, 0])) and float(np.ptp(hull[:, 1])) > 24
            centre_x = float(np.clip(hull[:, 0].mean(), 0, width))
            if (
                hull[:, 0].min() <= 0
                and hull[:, 0].max() >= width
                and hull[:, 1].min() <= 0 <= height <= hull[:, 1].max()
            ):
                placed.setdefault((width - 30, height - 8), []).append(name)  # under everything: in a corner
                continue
            spot = (
                int(centre_x),
                int(np.clip(hull[:, 1].mean(), 14, height - 6) if inside else max(hull[:, 1].min() - 6, 14)),
            )
            if spot[0] < width:
                placed.setdefault(spot, []).append(name)  # boxes seen one behind the other share a label
        for spot, names_here in placed.items():
            _text(canvas, " / ".join(names_here), spot, 0.38, label, "centre", backdrop=True)
        ring = project(np.vstack([frustum, apex[None]]))
        _text(
            canvas,
            f"{pose.camera} view, {depth:.2f} m",
            (ring[:, 0].mean(), ring[:, 1].max() + 16),
            0.4,
            (30, 130, 30),
            "centre",
            backdrop=True,
        )
        mesh = project(vertices)
        top_vertex = mesh[int(np.argmin(mesh[:, 1]))]
        _text(
            canvas,
            "mesh (refined surface)",
            (mesh[:, 0].min() - 6, top_vertex[1] + 12),
            0.42,
            (150, 100, 20),
            "right",
            backdrop=True,
        )
        # The robot's label just above its topmost capsule (axis end minus radius, in pixels).
        tops = np.vstack([project(ends) - [0.0, radius * metre_px] for _, ends, radius, tool in capsules if not tool])
        highest = tops[int(np.argmin(tops[:, 1]))]
        _text(
            canvas,
            "IRB 4600 (collision capsules)",
            (highest[0], max(highest[1] - 6, 14)),
            0.4,
            (30, 70, 160),
            "centre",
            backdrop=True,
        )

        # Axes: ticks every 0.5 m.
        for axis, along in ((horizontal, True), (vertical, False)):
            for value in np.arange(np.ceil(low[axis] / 0.5) * 0.5, high[axis], 0.5):
                if along:
                    x = pad_l + (value - low[axis]) * metre_px
                    cv2.line(panel, _px((x, pad_t + height)), _px((x, pad_t + height + 5)), INK, 1)
                    _text(panel, f"{value:.1f}", (x, pad_t + height + 19), 0.38, INK, "centre")
                else:
                    y = pad_t + (high[axis] - value) * metre_px
                    cv2.line(panel, _px((pad_l - 5, y)), _px((pad_l, y)), INK, 1)
                    _text(panel, f"{value:.1f}", (pad_l - 8, y + 4), 0.38, INK, "right")
        cv2.rectangle(panel, (pad_l, pad_t), (pad_l + width - 1, pad_t + height - 1), GREY, 1)
        names = "xyz"
        _text(panel, f"{names[horizontal]} (m)", (pad_l + width / 2, pad_t + height + 38), 0.42, INK, "centre")
        _text(panel, f"{names[vertical]} (m)", (pad_l - 8, pad_t - 8), 0.42, INK, "right")
        _text(panel, title, (pad_l + width, pad_t - 10), 0.5, INK, "right")
        panels.append(panel)

    height = max(p.shape[0] for p in panels)
    panels = [np.vstack([p, np.full((height - p.shape[0], p.shape[1], 3), 255, np.uint8)]) for p in panels]
    body = np.hstack(panels)
    header = np.full((34, body.shape[1], 3), 255, np.uint8)
    _text(
        header,
        f"The simulated cell (robot base frame, orthographic): the collision model's capsules at refined scan view "
        f"{capture.name} (joints {', '.join(f'{q:.0f}' for q in np.degrees(joints))} deg), the refined surface, "
        f"{pose.camera}'s view and config obstacles",
        (12, 22),
        0.45,
    )
    return _write_png(out / "cell.png", np.vstack([header, body]))


# ---------------------------------------------------------------- a Rerun view


def rerun_png(session: Path, out: Path, wait_s: float = 30.0) -> Path | None:
    """The Rerun viewer (rerun-sdk's binary) on the session's recording under Xvfb, screenshotted.

    The viewer gets the project's own layout (cellctl.cell.rerun_log.blueprint) with the 3D eye set,
    the time cursor following the end of the recording and the side panels hidden. Xvfb runs without
    the Composite extension: otherwise the viewer picks a 32-bit visual whose Vulkan frames the
    screenshot does not see (it comes out black). Software rendering (Mesa's lavapipe) is slow, so the
    screenshot is taken wait_s after start. None (and a message) when a tool is missing.
    """
    import os

    import cv2
    import numpy as np
    import rerun.blueprint as rrb

    from bench.processes import free_port
    from cellctl.cell.replay import session_config
    from cellctl.cell.rerun_log import RECORDING_FILE, _rerun_executable, blueprint

    missing = [tool for tool in ("Xvfb", "import", "xdotool") if shutil.which(tool) is None]
    if missing:
        print(
            f"figures: rerun skipped: {', '.join(missing)} not installed (apt-get install -y xvfb imagemagick "
            "xdotool mesa-vulkan-drivers)",
            file=sys.stderr,
        )
        return None
    recording = session / RECORDING_FILE
    layout = blueprint([camera.name for camera in session_config(session).cameras])
    view = layout.root_container.contents[0]
    view.properties.update(
        rrb.Spatial3DView(
            origin="/world",
            eye_controls=rrb.EyeControls3D(position=[-1.6, 2.4, 2.7], look_target=[1.3, 0.0, 0.9], eye_up=[0, 0, 1]),
        ).properties
    )
    layout.time_panel = rrb.TimePanel(state="collapsed", play_state="following")
    layout.blueprint_panel = rrb.BlueprintPanel(state="hidden")
    layout.selection_panel = rrb.SelectionPanel(state="hidden")
    with tempfile.TemporaryDirectory(prefix="cellctl-figures-") as temporary:
        work = Path(temporary)
        layout.save("cellctl", str(work / "figure.rbl"))
        display = next(f":{n}" for n in range(71, 99) if not Path(f"/tmp/.X11-unix/X{n}").exists())
        port = free_port()
        (work / "runtime").mkdir(mode=0o700)
        env = {
            **os.environ,
            "DISPLAY": display,
            "WGPU_BACKEND": "vulkan",
            "XDG_RUNTIME_DIR": str(work / "runtime"),
            "HOME": str(work),  # the viewer's saved state and analytics stay out of the user's home
            "XDG_DATA_HOME": str(work / "data"),
            "XDG_CONFIG_HOME": str(work / "config"),
            "XDG_CACHE_HOME": str(work / "cache"),
        }
        server = subprocess.Popen(
            ["Xvfb", display, "-screen", "0", "1600x1000x24", "-nolisten", "tcp", "-extension", "Composite"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        viewer = None
        try:
            time.sleep(2.0)
            viewer = subprocess.Popen(
                [str(_rerun_executable()), "--port", str(port), str(recording), str(work / "figure.rbl")],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            time.sleep(3.0)
            subprocess.run(["xdotool", "mousemove", "1599", "999"], env=env, check=False)  # no hover tooltips
            time.sleep(wait_s)
            if viewer.poll() is not None:
                print("figures: rerun skipped: the viewer exited (no usable Vulkan driver?)", file=sys.stderr)
                return None
            shot = work / "shot.png"
            subprocess.run(["import", "-window", "root", str(shot)], env=env, check=True)
        finally:
            for child in (viewer, server):
                if child is not None and child.poll() is None:
                    child.terminate()
                    try:
                        child.wait(5.0)
                    except subprocess.TimeoutExpired:
                        child.kill()
                        child.wait()
        image = cv2.imread(str(shot))
    if image is None or float(image.mean()) < 2.0:
        print("figures: rerun skipped: the screenshot is black (see rerun_png's docstring)", file=sys.stderr)
        return None
    small = cv2.resize(image, (1200, 750), interpolation=cv2.INTER_AREA).astype(np.int32)
    five_bits = (np.minimum(small + 4, 255) & 0xF8).astype(np.uint8)  # 5 bits a channel: half the PNG's size
    return _write_png(out / "rerun.png", five_bits)


# ---------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.figures", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the PNGs (default docs/figures)")
    parser.add_argument("--session", type=Path, help="a demo session folder (default: run the demo first)")
    parser.add_argument("--only", nargs="+", choices=FIGURES, default=list(FIGURES), help="draw only these")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    written = []
    if "packml" in args.only:
        written.append(packml_png(args.out))
    needs_session = [name for name in args.only if name != "packml"]
    with tempfile.TemporaryDirectory(prefix="cellctl-figures-demo-") as temporary:
        if needs_session:
            session = session_folder(args.session) if args.session else demo_session(Path(temporary))
            print(f"figures: session {session}", file=sys.stderr)
        if "spray" in args.only:
            written.append(spray_png(session, args.out))
        if "cell" in args.only:
            written.append(cell_png(session, args.out))
        if "rerun" in args.only:
            shot = rerun_png(session, args.out)
            if shot is not None:
                written.append(shot)
    for path in written:
        print(f"wrote {path} ({path.stat().st_size / 1000:.0f} kB)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
