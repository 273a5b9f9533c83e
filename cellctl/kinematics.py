"""Forward and analytic inverse kinematics of the ABB IRB 4600-60/2.05, vectorised over poses.

The arm is ortho-parallel with a spherical wrist (OPW: a1 0.175, a2 -0.175, b 0, c1 0.495, c2 0.900,
c3 0.960, c4 0.135 m). The joint chain below is the ROS-Industrial description (abb_irb4600_support,
irb4600_60_205_macro.xacro), whose joint values and tool0 frame are those the ABB controller reports
(CJointT, CRobT with tool0):

    joint 1  z axis at (0, 0, c1)          joint 4  x axis at (0, 0, -a2) of link 3
    joint 2  y axis at (a1, 0, 0)          joint 5  y axis at (c3, 0, 0)
    joint 3  y axis at (0, 0, c2)          joint 6  x axis at (c4, 0, 0); tool0 = link 6 * Ry(pi/2)

so at zero joints tool0 is at (a1 + c3 + c4, 0, c1 + c2 - a2) = (1.270, 0, 1.570) m with its z axis
along +x. Inverse kinematics (derivation in the comments of ik_batch): the wrist centre gives joint 1
(front or back), joints 2 and 3 (elbow up or down) by the law of cosines, and the wrist rotation
R = Rx(q4) Ry(q5) Rx(q6) gives joints 4 to 6 (two flips): up to eight solutions, plus the +-2 pi
turns of joints 4 and 6 that their +-400 degree range allows.

Written in numpy rather than taking py-opw-kinematics: the whole solver is ~60 lines, has no
compiled dependency, solves thousands of poses in one vectorised call (what the planners need), and
is tested against the ROS-Industrial chain and by round trips.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class OpwParameters:
    """OPW geometry in metres (b, the lateral offset, is zero for the IRB 4600)."""

    a1: float = 0.175
    a2: float = -0.175
    b: float = 0.0
    c1: float = 0.495
    c2: float = 0.900
    c3: float = 0.960
    c4: float = 0.135


IRB4600_60_205 = OpwParameters()
P = IRB4600_60_205

# Product specification IRB 4600-60/2.05 (and the ROS-Industrial URDF limits, which agree).
JOINT_LIMITS_DEG = np.array(
    [[-180.0, 180.0], [-90.0, 150.0], [-180.0, 75.0], [-400.0, 400.0], [-125.0, 120.0], [-400.0, 400.0]]
)
JOINT_LIMITS_RAD = np.radians(JOINT_LIMITS_DEG)
JOINT_SPEEDS_DEG_S = np.array([175.0, 175.0, 175.0, 250.0, 250.0, 360.0])
JOINT_SPEEDS_RAD_S = np.radians(JOINT_SPEEDS_DEG_S)

# A retracted, upright posture clear of a mesh 1.4 m in front (planners start and end their tours here).
READY_JOINTS_DEG = np.array([0.0, -30.0, 30.0, 0.0, 60.0, 0.0])
READY_JOINTS_RAD = np.radians(READY_JOINTS_DEG)

# Planners keep this far inside the limits (a move planned onto a limit fails on the controller).
PLANNING_MARGIN_RAD = np.radians(1.0)

# Within this margin (rad) of a limit a joint still counts as inside (round-off of 180 degrees etc.).
LIMIT_TOLERANCE_RAD = 1e-9
# Below this |sin q5| (rad) the wrist is singular: q4 and q6 turn about the same axis.
WRIST_SINGULAR = 1e-9
TOOL0_IN_LINK6 = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


# ---------------------------------------------------------------- forward kinematics


def _rot(axis: int, angles: Array) -> Array:
    """(N, 3, 3) rotations about the x (0), y (1) or z (2) axis."""
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros((*angles.shape, 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def _transform(rotation: Array, offset: ArrayLike) -> Array:
    out = np.zeros((*rotation.shape[:-2], 4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = offset
    out[..., 3, 3] = 1.0
    return out


_AXES = (2, 1, 1, 0, 1, 0)


def _offsets(params: OpwParameters) -> list[tuple[float, float, float]]:
    return [
        (0.0, 0.0, params.c1),
        (params.a1, 0.0, 0.0),
        (0.0, 0.0, params.c2),
        (0.0, params.b, -params.a2),
        (params.c3, 0.0, 0.0),
        (params.c4, 0.0, 0.0),
    ]


def link_frames(joints_rad: ArrayLike, params: OpwParameters = P) -> Array:
    """(N, 8, 4, 4) frames in the base frame: base, link_1 .. link_6, tool0 (a (6,) input gives (8, 4, 4))."""
    q = np.asarray(joints_rad, float)
    single = q.ndim == 1
    q = np.atleast_2d(q)
    frames = np.empty((len(q), 8, 4, 4))
    frames[:, 0] = np.eye(4)
    current = np.broadcast_to(np.eye(4), (len(q), 4, 4))
    for k, (axis, offset) in enumerate(zip(_AXES, _offsets(params), strict=True)):
        current = current @ _transform(_rot(axis, q[:, k]), offset)
        frames[:, k + 1] = current
    frames[:, 7] = current @ TOOL0_IN_LINK6
    return frames[0] if single else frames


def fk(joints_rad: ArrayLike, params: OpwParameters = P) -> Array:
    """tool0_in_base (4x4) of joints (6,) in radians; (N, 6) gives (N, 4, 4)."""
    return link_frames(joints_rad, params)[..., 7, :, :]


# ---------------------------------------------------------------- inverse kinematics


def ik_batch(
    tool0_in_base: ArrayLike, params: OpwParameters = P, q4_ref: ArrayLike | None = None
) -> tuple[Array, NDArray[np.bool_]]:
    """The eight closed-form branches for (N, 4, 4) poses: joints (N, 8, 6) and reachable (N, 8).

    Branch index bits: 4 = joint 1 turned back (wrist centre behind axis 1), 2 = elbow down, 1 = wrist
    flipped. Joints 4 and 6 are in (-pi, pi]; limits are not applied here (see within_limits). At a
    wrist singularity (q5 = 0) q4 is set to q4_ref (default 0) and q6 takes the rest of the turn.
    """
    if params.b != 0.0:
        raise ValueError("this solver assumes the OPW lateral offset b = 0 (true for the IRB 4600)")
    poses = np.asarray(tool0_in_base, float).reshape(-1, 4, 4)
    n = len(poses)
    rotation = poses[:, :3, :3]
    # Wrist centre: c4 back from tool0 along its z axis (joint 6's axis).
    centre = poses[:, :3, 3] - params.c4 * rotation[:, :, 2]
    radius = np.hypot(centre[:, 0], centre[:, 1])
    theta1_front = np.where(radius > 1e-12, np.arctan2(centre[:, 1], centre[:, 0]), 0.0)
    theta1_back = _wrap(theta1_front + np.pi)
    height = centre[:, 2] - params.c1
    # In the arm plane, the wrist centre relative to joint 2 is (u, height); u = r - a1 in front,
    # -r - a1 with joint 1 turned back.
    e = -params.a2  # joint 4's offset above the forearm line
    kappa = np.hypot(params.c3, e)
    psi = np.arctan2(params.c3, e)
    joints = np.full((n, 8, 6), np.nan)
    ok = np.zeros((n, 8), bool)
    for back in (0, 1):
        u = (-radius - params.a1) if back else (radius - params.a1)
        theta1 = theta1_back if back else theta1_front
        s2 = u * u + height * height
        # Joint 2 -> wrist centre in the link 2 frame: (c3 cos q3 + e sin q3, c2 - c3 sin q3 + e cos q3);
        # its squared length is c2^2 + kappa^2 + 2 c2 (e cos q3 - c3 sin q3), and
        # e cos q3 - c3 sin q3 = kappa cos(q3 + psi).
        cos_arg = (s2 - params.c2**2 - kappa**2) / (2.0 * params.c2 * kappa)
        reachable = np.abs(cos_arg) <= 1.0 + 1e-12
        phi = np.arccos(np.clip(cos_arg, -1.0, 1.0))
        for down in (0, 1):
            theta3 = _wrap((-phi if down else phi) - psi)
            wx = params.c3 * np.cos(theta3) + e * np.sin(theta3)
            wz = params.c2 - params.c3 * np.sin(theta3) + e * np.cos(theta3)
            # Ry(q2) turns the link-2 vector's angle (measured from z towards x) by q2.
            theta2 = _wrap(np.arctan2(u, height) - np.arctan2(wx, wz))
            r03 = _rot(2, theta1) @ _rot(1, theta2 + theta3)
            # Wrist: Rx(q4) Ry(q5) Rx(q6) = R03^T R Ry(-pi/2), whose first column is
            # (cos q5, sin q4 sin q5, -cos q4 sin q5) and first row (cos q5, sin q5 sin q6, sin q5 cos q6).
            wrist = np.swapaxes(r03, 1, 2) @ rotation @ TOOL0_IN_LINK6[:3, :3].T
            sin5 = np.hypot(wrist[:, 1, 0], wrist[:, 2, 0])
            theta5 = np.arctan2(sin5, wrist[:, 0, 0])
            theta4 = np.arctan2(wrist[:, 1, 0], -wrist[:, 2, 0])
            theta6 = np.arctan2(wrist[:, 0, 1], wrist[:, 0, 2])
            singular = sin5 < WRIST_SINGULAR
            if singular.any():
                ref = np.zeros(n) if q4_ref is None else np.broadcast_to(np.asarray(q4_ref, float), (n,))
                # q5 = 0: the wrist is Rx(q4 + q6); its (2, 1) and (1, 1) entries are sin and cos of the sum.
                total = np.arctan2(wrist[:, 2, 1], wrist[:, 1, 1])
                theta4 = np.where(singular, _wrap(ref), theta4)
                theta6 = np.where(singular, _wrap(total - theta4), theta6)
            for flip in (0, 1):
                index = 4 * back + 2 * down + flip
                if flip:
                    joints[:, index] = np.column_stack(
                        [theta1, theta2, theta3, _wrap(theta4 + np.pi), -theta5, _wrap(theta6 + np.pi)]
                    )
                else:
                    joints[:, index] = np.column_stack([theta1, theta2, theta3, theta4, theta5, theta6])
                ok[:, index] = reachable
    return joints, ok


def _wrap(angle: ArrayLike) -> Array:
    """Angle in (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, float), 2.0 * np.pi)


def within_limits(joints_rad: ArrayLike, tolerance: float = LIMIT_TOLERANCE_RAD) -> NDArray[np.bool_]:
    """True where every joint of (..., 6) lies within JOINT_LIMITS_RAD."""
    q = np.asarray(joints_rad, float)
    low, high = JOINT_LIMITS_RAD[:, 0] - tolerance, JOINT_LIMITS_RAD[:, 1] + tolerance
    inside: NDArray[np.bool_] = np.all((q >= low) & (q <= high), axis=-1)
    return inside


def turn_variants(joints_rad: ArrayLike) -> Array:
    """Every version of one solution with joints 4 and 6 turned by multiples of 2 pi, within limits."""
    q = np.asarray(joints_rad, float)
    out = []
    for k4 in (-2, -1, 0, 1, 2):
        for k6 in (-2, -1, 0, 1, 2):
            candidate = q.copy()
            candidate[3] += 2.0 * np.pi * k4
            candidate[5] += 2.0 * np.pi * k6
            if within_limits(candidate):
                out.append(candidate)
    return np.array(out).reshape(-1, 6)


def ik(tool0_in_base: ArrayLike, params: OpwParameters = P) -> list[Array]:
    """All joint solutions (radians) within the limits that put tool0 at the pose, branch by branch."""
    joints, ok = ik_batch(tool0_in_base, params)
    solutions: list[Array] = []
    for branch in range(8):
        if ok[0, branch]:
            solutions.extend(turn_variants(joints[0, branch]))
    return solutions


def closest_turn(joints_rad: ArrayLike, reference_rad: ArrayLike) -> Array:
    """(..., 6) solutions with joints 4 and 6 turned by 2 pi k to lie nearest the reference, kept in limits."""
    q = np.array(joints_rad, float, copy=True)
    ref = np.broadcast_to(np.asarray(reference_rad, float), q.shape)
    for k in (3, 5):
        turned = q[..., k] + 2.0 * np.pi * np.round((ref[..., k] - q[..., k]) / (2.0 * np.pi))
        low, high = JOINT_LIMITS_RAD[k]
        turned = np.where(turned > high + LIMIT_TOLERANCE_RAD, turned - 2.0 * np.pi, turned)
        turned = np.where(turned < low - LIMIT_TOLERANCE_RAD, turned + 2.0 * np.pi, turned)
        q[..., k] = turned
    return q


def joint_distance(a: ArrayLike, b: ArrayLike) -> Array:
    """Time-like distance between joint vectors: the slowest joint's |delta| / speed (seconds)."""
    distance: Array = np.max(np.abs(np.asarray(a, float) - np.asarray(b, float)) / JOINT_SPEEDS_RAD_S, axis=-1)
    return distance


def ik_nearest(
    tool0_in_base: ArrayLike, current_joints: ArrayLike, params: OpwParameters = P, margin_rad: float = 0.0
) -> Array | None:
    """The solution within limits reached fastest from current_joints (radians), or None if unreachable.

    margin_rad: keep that far inside the limits (planners pass PLANNING_MARGIN_RAD).
    """
    current = np.asarray(current_joints, float)
    joints, ok = ik_batch(tool0_in_base, params, q4_ref=current[3])
    candidates = closest_turn(joints[0][ok[0]], current)
    candidates = candidates[within_limits(candidates, LIMIT_TOLERANCE_RAD - margin_rad)]
    if len(candidates) == 0:
        return None
    cost = joint_distance(candidates, current) + 1e-3 * np.linalg.norm(candidates - current, axis=1)
    nearest: Array = candidates[int(np.argmin(cost))]
    return nearest


def travel_time_s(a: ArrayLike, b: ArrayLike, speed_fraction: float = 1.0) -> float:
    """Time of a joint move from a to b with every joint at most at its rated speed times speed_fraction."""
    return float(joint_distance(a, b)) / speed_fraction


# ---------------------------------------------------------------- ABB configuration data


def abb_configuration(joints_rad: ArrayLike, params: OpwParameters = P) -> tuple[int, int, int, int]:
    """ABB confdata (cf1, cf4, cf6, cfx) of one joint solution, as in a robtarget.

    cf1, cf4, cf6: the quadrant of joints 1, 4, 6 (floor(q / 90 degrees), so -1 for -90..0).
    cfx (IRB 4600 and other serial arms): 4 if the wrist centre is behind axis 1, + 2 if it is
    behind the lower arm (link 2), + 1 if joint 5 is negative.
    """
    q = np.asarray(joints_rad, float)
    frames = link_frames(q, params)
    centre = frames[5, :3, 3]
    # In front of axis 1: the wrist centre along link 1's x axis (from axis 1, not from axis 2).
    link1 = frames[1]
    ahead_axis1 = float(link1[:3, 0] @ (centre - link1[:3, 3]))
    # In front of the lower arm: along link 2's x axis, measured from the line joint 2 - joint 3.
    link2 = frames[2]
    ahead_lower_arm = float(link2[:3, 0] @ (centre - link2[:3, 3]))
    cfx = (4 if ahead_axis1 < 0 else 0) + (2 if ahead_lower_arm < 0 else 0) + (1 if q[4] < 0 else 0)
    quadrant = np.floor(np.array([q[0], q[3], q[5]]) / (np.pi / 2.0) + 1e-12).astype(int)
    return int(quadrant[0]), int(quadrant[1]), int(quadrant[2]), cfx


# ---------------------------------------------------------------- a real robot's geometric error

OPW_LENGTHS = ("a1", "a2", "c1", "c2", "c3", "c4")


@dataclass(frozen=True)
class KinematicError:
    """A real arm's geometry off the nominal: the six OPW lengths (m) and the six joint zero offsets (rad).

    The controller reports (CRobT) the nominal forward kinematics of its measured joints, while the
    flange sits where the true geometry puts it: lengths off by tenths of a millimetre and offsets by
    tenths of a milliradian give an IRB 4600 without the Absolute Accuracy option its 0.5-1 mm
    absolute error, smooth over the poses (its repeatability is ten times better).
    """

    lengths_m: tuple[float, ...] = (0.0,) * 6
    offsets_rad: tuple[float, ...] = (0.0,) * 6

    @classmethod
    def draw(cls, rng: np.random.Generator, length_sigma_m: float, offset_sigma_rad: float) -> KinematicError:
        lengths = rng.normal(0.0, length_sigma_m, 6)
        offsets = rng.normal(0.0, offset_sigma_rad, 6)
        return cls(tuple(float(v) for v in lengths), tuple(float(v) for v in offsets))

    def parameters(self, nominal: OpwParameters = P) -> OpwParameters:
        """The arm's true OPW geometry."""
        changed = {k: getattr(nominal, k) + d for k, d in zip(OPW_LENGTHS, self.lengths_m, strict=True)}
        return OpwParameters(**{**nominal.__dict__, **changed})

    def true_flange(self, joints_rad: ArrayLike) -> Array:
        """Where tool0 physically is at these joints: (6,) -> (4, 4), (N, 6) -> (N, 4, 4)."""
        return fk(np.asarray(joints_rad, float) + np.asarray(self.offsets_rad), self.parameters())

    def frame_parts(self) -> tuple[Array, Array, KinematicError]:
        """(base, flange, rest) with true_flange(q) = base @ rest.true_flange(q) @ flange for every q.

        The shoulder height c1 and the joint-1 offset move the whole arm in the base frame (base: a
        shift along and a turn about z), the flange length c4 and the joint-6 offset move the flange in
        its own frame (flange): no pose the controller reports tells them from a change of base frame
        or of the tool (a camera's mount), so a cell's coordinates are those of base^-1 and its
        hand-eye mount is flange @ the true one. rest is the error with these four zero."""
        lengths, offsets = list(self.lengths_m), list(self.offsets_rad)

        def along_z(shift_m: float, turn_rad: float) -> Array:
            c, s = np.cos(turn_rad), np.sin(turn_rad)
            return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, shift_m], [0.0, 0.0, 0.0, 1.0]])

        base, flange = along_z(lengths[2], offsets[0]), along_z(lengths[5], offsets[5])
        lengths[2] = lengths[5] = offsets[0] = offsets[5] = 0.0
        return base, flange, KinematicError(tuple(lengths), tuple(offsets))
