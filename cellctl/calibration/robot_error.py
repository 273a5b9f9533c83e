"""The robot's kinematic errors as unknowns of the hand-eye bundle adjustment (an IRB 4600 model).

The reported flange poses are the nominal kinematics of the robot's joints (recovered by inverse
kinematics, the branch nearest the ready posture); the true ones follow from the 12 parameters of
cellctl.kinematics.KinematicError, estimated in units of their prior sigma: the part the views
determine is estimated, and the part they cannot (INSEPARABLE: the joint-6 offset and the flange
length act exactly as a change of the flange frame, camera_in_tcp; the joint-1 offset and the
shoulder height as one of the base frame) enters the sigma through its prior: the group's sigma, the
spec's pooled with what the arm's other parameters show (refine._kinematic_sigma).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellctl import kinematics
from cellctl.formats import CalibrationDataset
from cellctl.geometry import transform_difference

# An IRB 4600 without the Absolute Accuracy option: tenths of a mm and of a mrad per parameter.
LENGTH_SIGMA_M = 0.3e-3
OFFSET_SIGMA_RAD = 0.3e-3
# Recorded joints must give the reported pose (the controller computes one from the other) to this.
JOINTS_MATCH_M = 1e-3
JOINTS_MATCH_RAD = 1e-3
# The parameters no hand-eye data separate from the two transforms (indices into the 12 unknowns,
# lengths a1 a2 c1 c2 c3 c4 then the six joint offsets): c1 and the joint-1 offset move the whole arm
# in the base frame (a change of target_in_base eye-in-hand, of camera_in_base eye-to-hand), c4 and
# the joint-6 offset move the flange in its own frame (camera_in_tcp, target_in_tcp). The views say
# nothing about them: their sigma is the arm's as its other parameters show it (not pooled from them).
INSEPARABLE = (2, 5, 6, 11)


def arm_joints(tcp_in_base: NDArray[Any], given: NDArray[Any] | None) -> NDArray[np.float64]:
    """The arm's joints at a reported flange pose: the recorded ones, checked against it, or else the
    inverse-kinematics branch nearest the ready posture; ValueError saying which is wrong."""
    tcp = np.asarray(tcp_in_base, float)
    if given is None:
        q = kinematics.ik_nearest(tcp, kinematics.READY_JOINTS_RAD)
        if q is None:
            raise ValueError("the reported flange pose is outside the IRB 4600's reach")
        return np.asarray(q, float)
    q = np.asarray(given, float).reshape(6)
    moved, turned = transform_difference(kinematics.fk(q), tcp)
    if moved > JOINTS_MATCH_M or turned > JOINTS_MATCH_RAD:
        raise ValueError(
            f"the joints put the flange {moved * 1000:.1f} mm / {turned * 1000:.1f} mrad from the reported tcp "
            "(usually a tool frame active when recording: the tcp must be the flange, tool0; else joints and "
            "pose of different moments or robots)"
        )
    return q


def check_dataset_joints(dataset: CalibrationDataset) -> None:
    """Every view of a calibration dataset within the IRB 4600's reach, its recorded joints (where
    given) agreeing with its tcp: ValueError naming poses.json's entry, its field and its image
    (checked before detection, so the index is the file's, not the usable views')."""
    for index, view in enumerate(dataset.views):
        try:
            arm_joints(view.tcp_in_base, view.joints_rad)
        except ValueError as error:
            field = "tcp" if view.joints_rad is None else "joints_deg"
            raise ValueError(f"poses.json field 'poses[{index}].{field}' ({view.image}): {error}") from None


class RobotKinematics:
    """true flange_i = reported_i @ fk(q_i)^-1 @ fk(q_i + offsets, P + lengths), lengths and offsets
    = sigma * u for the 12 unknowns u."""

    count = 12

    def __init__(
        self,
        tcp_in_base: NDArray[Any],
        length_sigma_m: float = LENGTH_SIGMA_M,
        offset_sigma_rad: float = OFFSET_SIGMA_RAD,
        joints: Sequence[NDArray[Any] | None] | None = None,
    ) -> None:
        """joints: the joints the controller reported at each pose where known (the pose does not say
        which inverse-kinematics branch the arm was in, and the errors act differently in each);
        elsewhere the branch nearest the ready posture."""
        chosen = []
        for i, tcp in enumerate(np.asarray(tcp_in_base, float)):
            try:
                chosen.append(arm_joints(tcp, joints[i] if joints is not None else None))
            except ValueError as error:
                raise ValueError(f"view {i}: {error}") from None
        self.joints = np.array(chosen)
        self.length_sigma_m = length_sigma_m
        self.offset_sigma_rad = offset_sigma_rad
        tcp = np.asarray(tcp_in_base, float)
        self._from_nominal = tcp @ np.linalg.inv(kinematics.fk(self.joints))

    def with_sigma(self, length_sigma_m: float, offset_sigma_rad: float) -> RobotKinematics:
        """The same poses with other prior sigmas (the unknowns' units change with them)."""
        other = copy.copy(self)
        other.length_sigma_m, other.offset_sigma_rad = length_sigma_m, offset_sigma_rad
        return other

    def sigmas(self) -> NDArray[np.float64]:
        """(12,) prior sigma of each unknown (m, rad): its group's (lengths, offsets)."""
        return np.asarray(np.r_[[self.length_sigma_m] * 6, [self.offset_sigma_rad] * 6], float)

    def error(self, u: NDArray[Any]) -> kinematics.KinematicError:
        values = (self.sigmas() * np.asarray(u[:12], float)).tolist()
        return kinematics.KinematicError(tuple(values[:6]), tuple(values[6:]))

    def poses(self, u: NDArray[Any]) -> NDArray[np.float64]:
        """(n, 4, 4) flange poses with the kinematic errors u."""
        return np.asarray(self._from_nominal @ self.error(u).true_flange(self.joints), float)
