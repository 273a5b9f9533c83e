"""The simulated IRC5's motion: plans moves the way the controller does and reports where it is.

No sockets here (the twin server in twin.py puts the protocol around it). The physics, kept small:

* A linear move interpolates the TCP (position linearly, orientation by the shortest rotation) and
  follows it in joint space by chaining ``ik_nearest`` every <= 10 mm / 2 degrees, like ``MoveL``
  with ``ConfL \\Off`` (the controller keeps the configuration it starts in). Each step takes the
  longest of: path length / TCP speed, rotation / orientation speed (500 deg/s, ABB's v-data) and,
  for every joint, |delta q| / rated joint speed (``JOINT_SPEEDS_RAD_S``, 175-360 deg/s). So a move
  through a near-singular wrist slows down on its joints, as on the robot.
* A joint move (``MoveAbsJ``) interpolates the joints linearly; the TCP speed caps the swept TCP path.
* Speed ramps: a move that starts from rest speeds up, and one ending in a fine point slows down,
  over ``RAMP_S`` (0.15 s; ABB publishes no acceleration figures for the arm, this is a typical
  ramp of a large robot at full acceleration). Moves blended through a zone neither stop nor ramp.
  The path is unchanged, only its timing: ``Segment.joints_at`` maps the wall of robot time onto the
  constant-speed timetable (derivation in ``ramp_warp``).
* Refusals the controller makes: a target outside reach or the joint limits (ERR REACH / LIMIT,
  as CalcJointT raises ERR_ROBLIMIT / ERR_OUTSIDE_REACH), and a path that leaves the reach or
  flips the wrist on the way (ERR MOTION; the robot would stop with 50024/50026 near a singularity).
  The twin refuses those before moving; the IRC5 stops on the way.
* Noise: the pose the controller reports is computed from its joints with its own kinematic model,
  so reported joints and pose agree; the physical flange differs from it by a small rigid error
  (sigma ``noise_mm`` per axis, and noise_mm / 1 m in rotation) drawn afresh at every stop, standing
  for repeatability and compliance. The camera simulator renders from ``true_flange_in_base``
  and the simulated world sprays from ``true_log`` (the same pose, logged);
  calibration and fusion see only what the controller reports.
* Geometry: the arm itself differs from the controller's model by a fixed
  ``kinematics.KinematicError`` drawn from the seed (OPW lengths and joint offsets, sigma
  ``KINEMATIC_SIGMA`` 0.2 mm / 0.2 mrad): about 0.5 mm absolute error, smooth over the poses, as an
  IRB 4600 without the Absolute Accuracy option.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cellctl import kinematics
from cellctl.geometry import invert_transform, make_transform, matrix_to_rotvec, rotvec_to_matrix
from drivers.robot.motion_log import MotionLog

ORIENTATION_SPEED_RAD_S = math.radians(500.0)  # v_ori of ABB's predefined speeddata
STEP_MM = 10.0  # linear path sampling
KINEMATIC_SIGMA = (0.2e-3, 0.2e-3)  # the arm's OPW lengths (m) and joint offsets (rad) off the model
STEP_RAD = math.radians(2.0)
JOINT_STEP_RAD = 0.02  # joint path sampling
MAX_JOINT_STEP_RAD = math.radians(30.0)  # a larger jump between samples is a wrist flip
WRIST_DEGENERATE_RAD = 1e-6  # |q5| below this: joints 4 and 6 share one axis (TCP error < 1 um)
RAMP_S = 0.15  # speed ramp from rest to cruise (and back), s; see the module docstring
HOME_JOINTS_RAD = tuple(float(q) for q in kinematics.READY_JOINTS_RAD)  # RobotConfig.home_joints_deg's default


def _nearest(candidates: NDArray[Any], previous: NDArray[Any]) -> NDArray[Any] | None:
    """The candidate (turned by 2 pi where joints 4 and 6 allow) reached fastest from previous."""
    if len(candidates) == 0:
        return None
    degenerate = np.abs(candidates[:, 4]) < WRIST_DEGENERATE_RAD
    if degenerate.any():
        # q5 ~ 0: the wrist is Rx(q4 + q6), only the sum matters (the solver's split is numerical
        # noise there); keep joint 4 where it was and give joint 6 the rest, as the controller does.
        candidates = candidates.copy()
        total = candidates[degenerate, 3] + candidates[degenerate, 5]
        candidates[degenerate, 3] = previous[3]
        candidates[degenerate, 5] = total - previous[3]
    turned = kinematics.closest_turn(candidates, previous)
    turned = turned[kinematics.within_limits(turned)]
    if len(turned) == 0:
        return None
    cost = kinematics.joint_distance(turned, previous) + 1e-3 * np.linalg.norm(turned - previous, axis=1)
    nearest: NDArray[Any] = turned[int(np.argmin(cost))]
    return nearest


class Refused(Exception):
    """The controller refuses a request: code (protocol error code) and a short text."""

    def __init__(self, code: str, text: str) -> None:
        super().__init__(f"{code} {text}")
        self.code = code
        self.text = text


def ramp_warp(t_s: float, cruise_s: float, up_s: float, down_s: float) -> tuple[float, float]:
    """(constant-speed time reached at t_s, total duration) of a move with linear speed ramps.

    Speed is normalised to 1 at cruise, so distance is measured in constant-speed seconds and the
    cruise-only move takes cruise_s. Ramping up over up_s at constant acceleration covers up_s / 2,
    ramping down over down_s covers down_s / 2. If cruise_s >= (up_s + down_s) / 2 the move reaches
    cruise speed and takes T = cruise_s + (up_s + down_s) / 2:
        s(t) = t^2 / (2 up_s)                 for t <= up_s
        s(t) = up_s / 2 + (t - up_s)          up to T - down_s
        s(t) = cruise_s - (T - t)^2 / (2 down_s)  after.
    Otherwise it peaks at p = sqrt(2 cruise_s / (up_s + down_s)) < 1 (same accelerations, p^2 (up_s +
    down_s) / 2 = cruise_s) and takes T = p (up_s + down_s), switching from the first to the last
    branch at p up_s.
    """
    ramps = up_s + down_s
    if ramps <= 0 or cruise_s <= 0:
        return min(max(t_s, 0.0), cruise_s), cruise_s
    if cruise_s >= ramps / 2:
        total = cruise_s + ramps / 2
        switch_up, switch_down = up_s, total - down_s
    else:
        peak = math.sqrt(2 * cruise_s / ramps)
        total = peak * ramps
        switch_up = switch_down = peak * up_s
    t = min(max(t_s, 0.0), total)
    if t <= switch_up and up_s > 0:
        return t * t / (2 * up_s), total
    if t >= switch_down and down_s > 0:
        return cruise_s - (total - t) ** 2 / (2 * down_s), total
    return up_s / 2 + (t - up_s), total


@dataclass(frozen=True)
class Segment:
    """One planned move: joint samples and the constant-speed time at which each is reached."""

    kind: str  # "ML" or "MJ"
    times_s: NDArray[Any]  # (N,), starting at 0: the timetable at constant (cruise) speed
    joints_rad: NDArray[Any]  # (N, 6)
    zone: str
    ramp_up_s: float = 0.0  # set when the move starts from rest
    ramp_down_s: float = 0.0  # set when it ends in a fine point
    outputs: tuple[tuple[float, int], ...] = ()  # nozzle output switches: (time into the move, value)
    number: int = 0  # the queued move (MQ) this is a piece of; 0 for ML / MJ

    @property
    def cruise_s(self) -> float:
        return float(self.times_s[-1])

    @property
    def duration_s(self) -> float:
        return ramp_warp(0.0, self.cruise_s, self.ramp_up_s, self.ramp_down_s)[1]

    @property
    def end_joints(self) -> NDArray[Any]:
        end: NDArray[Any] = self.joints_rad[-1]
        return end

    def joints_at(self, t_s: float) -> NDArray[Any]:
        if t_s >= self.duration_s:
            return self.end_joints.copy()
        s, _ = ramp_warp(t_s, self.cruise_s, self.ramp_up_s, self.ramp_down_s)
        return np.array([np.interp(s, self.times_s, self.joints_rad[:, k]) for k in range(6)])

    def joints_at_many(self, t_s: NDArray[Any]) -> NDArray[Any]:
        """joints_at for many times: (K,) -> (K, 6)."""
        s = np.array([ramp_warp(float(t), self.cruise_s, self.ramp_up_s, self.ramp_down_s)[0] for t in t_s])
        return np.stack([np.interp(s, self.times_s, self.joints_rad[:, k]) for k in range(6)], axis=1)

    def output_at(self, t_s: NDArray[Any], before: int) -> NDArray[Any]:
        """The nozzle output at times into the move (K,), given its value before the move."""
        value = np.full(len(t_s), before, np.int8)
        for at_s, switched in self.outputs:
            value[np.asarray(t_s) >= at_s] = switched
        return value


def arm_error(seed: int, sigma: tuple[float, float] = KINEMATIC_SIGMA) -> kinematics.KinematicError:
    """The arm twin's fixed kinematic error for a seed (its own random stream, apart from the pose noise)."""
    return kinematics.KinematicError.draw(np.random.default_rng([seed, 4600]), *sigma)


class SimController:
    """The motion state of the simulated robot; thread-safe."""

    def __init__(
        self,
        joints_rad: ArrayLike = HOME_JOINTS_RAD,
        *,
        time_scale: float = 0.0,
        noise_mm: float = 0.03,
        seed: int = 1,
        kinematic_sigma: tuple[float, float] = KINEMATIC_SIGMA,
    ) -> None:
        self.time_scale = float(time_scale)
        # its own stream: the same seed gives the same pose noise with or without a kinematic error
        self.kinematic_error = arm_error(seed, kinematic_sigma)
        self.noise_mm = float(noise_mm)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.RLock()
        self._joints = np.asarray(joints_rad, float).copy()
        self._segment: Segment | None = None
        self._segment_wall_start = 0.0
        self._tool_in_flange = np.eye(4)
        self._pose_error = self._draw_error()
        self._at_rest = True  # the next move ramps up
        self.motion_time_s = 0.0  # robot time spent moving, summed over every move (the cell's clock)
        self._nozzle = 0  # the nozzle output (doNozzle) outside a move, or before the active one
        self.log = MotionLog()  # the active TCP and the nozzle every 20 ms of motion (LOG)
        # the same samples where the active tool physically was (the true arm, the stop's pose error):
        # what the simulated world sprays from; truth, never served over the protocol
        self.true_log = MotionLog()
        self.tool_load: tuple[float, tuple[float, ...]] | None = None  # (kg, cog m) from LOAD; no dynamics

    # ------------------------------------------------------------ state

    @property
    def tool_in_flange(self) -> NDArray[Any]:
        with self._lock:
            return self._tool_in_flange.copy()

    def set_tool(self, tool_in_flange: ArrayLike) -> None:
        with self._lock:
            self._tool_in_flange = np.asarray(tool_in_flange, float).copy()

    def joints(self) -> NDArray[Any]:
        """The joints now (CJointT), mid-move included."""
        with self._lock:
            if self._segment is None:
                return self._joints.copy()
            return self._segment.joints_at(self._robot_elapsed_s())

    def tcp_pose(self) -> NDArray[Any]:
        """The active tool's TCP in the base frame as the controller reports it (CRobT)."""
        with self._lock:
            return kinematics.fk(self.joints()) @ self._tool_in_flange

    def true_flange_in_base(self) -> NDArray[Any]:
        """Where the flange physically is (what a camera on it sees), not what the controller reports."""
        with self._lock:
            true: NDArray[Any] = self.kinematic_error.true_flange(self.joints()) @ self._pose_error
            return true

    @property
    def nozzle(self) -> int:
        """The nozzle output now (0/1), switched by the active move's triggers."""
        with self._lock:
            if self._segment is None:
                return self._nozzle
            elapsed = np.array([self._robot_elapsed_s()])
            return int(self._segment.output_at(elapsed, self._nozzle)[0])

    def set_nozzle(self, value: int) -> None:
        """Set the output at once (SetDO): STOP, a lost client, a switch where a path ends."""
        with self._lock:
            self._nozzle = int(value)

    @property
    def moving(self) -> bool:
        with self._lock:
            return self._segment is not None

    # ------------------------------------------------------------ planning

    def plan_linear(self, tcp_in_base: ArrayLike, speed_mm_s: float, zone: str, start_rad: ArrayLike) -> Segment:
        """The MoveL from start_rad to the TCP target with the active tool; Refused if the controller would."""
        start = np.asarray(start_rad, float)
        tool0_target = np.asarray(tcp_in_base, float) @ invert_transform(self.tool_in_flange)
        end = kinematics.ik_nearest(tool0_target, start)
        if end is None:
            x, y, z = tool0_target[:3, 3] * 1000.0
            raise Refused("REACH", f"target [{x:.0f},{y:.0f},{z:.0f}] outside reach or joint limits")
        tool = self.tool_in_flange
        tcp_start = kinematics.fk(start) @ tool
        tcp_end = np.asarray(tcp_in_base, float)
        distance_mm = 1000.0 * float(np.linalg.norm(tcp_end[:3, 3] - tcp_start[:3, 3]))
        relative = matrix_to_rotvec(tcp_start[:3, :3].T @ tcp_end[:3, :3])
        angle = float(np.linalg.norm(relative))
        steps = max(1, math.ceil(distance_mm / STEP_MM), math.ceil(angle / STEP_RAD))
        fractions = np.arange(1, steps + 1) / steps
        tool_inverse = invert_transform(tool)
        samples = np.array(
            [
                make_transform(
                    tcp_start[:3, :3] @ rotvec_to_matrix(relative * s),
                    tcp_start[:3, 3] + s * (tcp_end[:3, 3] - tcp_start[:3, 3]),
                )
                @ tool_inverse
                for s in fractions
            ]
        )
        # Every sample's closed-form branches at once; then follow the path, taking at each sample the
        # solution reached fastest from the previous one (ik_nearest's rule, without re-solving).
        branches, reachable = kinematics.ik_batch(samples, q4_ref=start[3])
        joints = [start]
        for i, s in enumerate(fractions):
            q = _nearest(branches[i][reachable[i]], joints[-1])
            if q is None:
                raise Refused("MOTION", f"linear path leaves the reach at {100 * s:.0f}% of the way")
            if float(np.max(np.abs(q - joints[-1]))) > MAX_JOINT_STEP_RAD:
                raise Refused("MOTION", f"linear path flips the wrist at {100 * s:.0f}% (near a singularity)")
            joints.append(q)
        path = np.array(joints)
        joint_time = np.max(np.abs(np.diff(path, axis=0)) / kinematics.JOINT_SPEEDS_RAD_S, axis=1)
        dt = np.maximum(joint_time, max(distance_mm / steps / speed_mm_s, angle / steps / ORIENTATION_SPEED_RAD_S))
        times = np.concatenate([[0.0], np.cumsum(dt)])
        return Segment("ML", times, path, zone)

    def plan_joint(
        self,
        joints_rad: ArrayLike,
        speed_mm_s: float,
        zone: str,
        start_rad: ArrayLike,
        tool_in_flange: ArrayLike | None = None,
    ) -> Segment:
        """The MoveAbsJ from start_rad to the joint target (the TCP speed capped for tool_in_flange, the
        active tool by default); Refused outside the joint limits."""
        start = np.asarray(start_rad, float)
        end = np.asarray(joints_rad, float)
        low, high = kinematics.JOINT_LIMITS_RAD[:, 0], kinematics.JOINT_LIMITS_RAD[:, 1]
        for k in range(6):
            if not low[k] - 1e-6 <= end[k] <= high[k] + 1e-6:
                raise Refused(
                    "LIMIT",
                    f"joint {k + 1} at {math.degrees(end[k]):.1f} deg outside "
                    f"{math.degrees(low[k]):.0f}..{math.degrees(high[k]):.0f}",
                )
        steps = max(1, math.ceil(float(np.max(np.abs(end - start))) / JOINT_STEP_RAD))
        samples = start + (end - start) * (np.arange(steps + 1)[:, None] / steps)
        tool = self.tool_in_flange if tool_in_flange is None else np.asarray(tool_in_flange, float)
        positions = (kinematics.fk(samples) @ tool)[:, :3, 3]
        path_mm = 1000.0 * np.linalg.norm(np.diff(positions, axis=0), axis=1)
        joint_time = np.max(np.abs(np.diff(samples, axis=0)) / kinematics.JOINT_SPEEDS_RAD_S, axis=1)
        dt = np.maximum(joint_time, path_mm / speed_mm_s)
        return Segment("MJ", np.concatenate([[0.0], np.cumsum(dt)]), samples, zone)

    # ------------------------------------------------------------ execution (called by the twin's executor)

    def begin(self, segment: Segment) -> Segment:
        """Start executing a planned move; returns it with its ramps (from rest: up; fine: down)."""
        with self._lock:
            self._joints = self.joints()
            if segment.kind != "MQ":  # a queued path's timing has its accelerations already
                segment = dataclasses.replace(
                    segment,
                    ramp_up_s=RAMP_S if self._at_rest else 0.0,
                    ramp_down_s=RAMP_S if segment.zone == "fine" else 0.0,
                )
            self._at_rest = segment.zone == "fine"
            self._segment = segment
            self._segment_wall_start = time.monotonic()
            return segment

    def wall_duration_s(self, segment: Segment) -> float:
        return segment.duration_s * self.time_scale

    def finished(self) -> bool:
        with self._lock:
            return self._segment is None or self._robot_elapsed_s() >= self._segment.duration_s

    def finish(self) -> None:
        """The active segment has run to its end: the robot stands at its last sample."""
        with self._lock:
            if self._segment is not None:
                self._record(self._segment, self._segment.duration_s)
                self.motion_time_s += self._segment.duration_s
                self._joints = self._segment.end_joints.copy()
                self._nozzle = int(self._segment.output_at(np.array([self._segment.duration_s]), self._nozzle)[0])
                self._segment = None
                self._pose_error = self._draw_error()

    def settle(self) -> None:
        """No move follows: the robot stands (the next move starts from rest, with its ramp)."""
        with self._lock:
            if self._segment is None:
                self._at_rest = True

    def halt(self) -> None:
        """Stop at once where the robot is now (StopMove + ClearPath)."""
        with self._lock:
            if self._segment is not None:
                elapsed = min(self._robot_elapsed_s(), self._segment.duration_s)
                self._record(self._segment, elapsed)
                self._nozzle = int(self._segment.output_at(np.array([elapsed]), self._nozzle)[0])
                self.motion_time_s += elapsed
                self._joints = self._segment.joints_at(elapsed)
                self._segment = None
                self._pose_error = self._draw_error()
            self._at_rest = True

    def _record(self, segment: Segment, executed_s: float) -> None:
        """The motion logs' samples over the executed part of a move: the TCP as the controller reports it
        (log) and where it physically was (true_log, as true_flange_in_base), each with the nozzle output."""
        tool, before, pose_error, arm = (
            self._tool_in_flange.copy(),
            self._nozzle,
            self._pose_error,
            self.kinematic_error,
        )
        self.log.record(
            self.motion_time_s,
            executed_s,
            lambda t: kinematics.fk(segment.joints_at_many(t)) @ tool,
            lambda t: segment.output_at(t, before),
        )
        self.true_log.record(
            self.motion_time_s,
            executed_s,
            lambda t: arm.true_flange(segment.joints_at_many(t)) @ pose_error @ tool,
            lambda t: segment.output_at(t, before),
        )

    def _robot_elapsed_s(self) -> float:
        if self._segment is None:
            return 0.0
        if self.time_scale <= 0:
            return self._segment.duration_s
        return (time.monotonic() - self._segment_wall_start) / self.time_scale

    def _draw_error(self) -> NDArray[Any]:
        sigma_m = self.noise_mm / 1000.0
        return make_transform(rotvec_to_matrix(self._rng.normal(0.0, sigma_m, 3)), self._rng.normal(0.0, sigma_m, 3))
