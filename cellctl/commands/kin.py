"""`cellctl kin fk|ik`: the IRB 4600-60/2.05 kinematics of the flange (tool0), as the controller sees it."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser("kin", help="forward and inverse kinematics of the robot's flange (tool0)")
    sub = parser.add_subparsers(dest="kin_command", required=True, metavar="fk|ik")
    fk = sub.add_parser("fk", help="joints in degrees -> tool0 pose {pos_mm, quat_wxyz}")
    fk.add_argument("joints_deg", nargs=6, type=float, metavar="J", help="joint angles J1..J6 in degrees")
    ik = sub.add_parser(
        "ik", help="tool0 pose (mm, quaternion w x y z) -> every joint solution in degrees (exit 1: out of reach)"
    )
    ik.add_argument("pose", nargs=7, type=float, metavar="V", help="X Y Z (mm) QW QX QY QZ")
    ik.add_argument("--near", nargs=6, type=float, metavar="J", help="also give the solution nearest these joints")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from cellctl import kinematics
    from cellctl.errors import CellctlError
    from cellctl.geometry import pose_from_robtarget, quaternion_norm_error, robtarget_from_pose

    given = args.joints_deg if args.kin_command == "fk" else args.pose + (args.near or [])
    if not np.all(np.isfinite(given)):
        shown = " ".join(f"{v:g}" for v in given)
        raise CellctlError(f"kin {args.kin_command}: every value must be a finite number, got {shown}")
    if args.kin_command == "fk":
        joints = np.radians(args.joints_deg)
        if not kinematics.within_limits(joints):
            low, high = kinematics.JOINT_LIMITS_DEG.T
            bad = [f"J{i + 1}={args.joints_deg[i]:g}" for i in range(6) if not low[i] <= args.joints_deg[i] <= high[i]]
            print(f"cellctl kin fk: warning: outside the joint limits: {', '.join(bad)}", file=sys.stderr)
        pos_mm, quat = robtarget_from_pose(kinematics.fk(joints))
        out = {"pos_mm": pos_mm, "quat_wxyz": quat, "conf": list(kinematics.abb_configuration(joints))}
        print(json.dumps(out))
        return 0
    x, y, z, *quat = args.pose
    norm = quaternion_norm_error(quat)
    if norm is not None:
        raise CellctlError(f"kin ik: the quaternion QW QX QY QZ must be a unit quaternion, has norm {norm:.6f}")
    pose = pose_from_robtarget([x, y, z], quat)
    solutions = kinematics.ik(pose)
    out = {
        "solutions": [np.degrees(s).tolist() for s in solutions],
        "conf": [list(kinematics.abb_configuration(s)) for s in solutions],
    }
    if args.near is not None:
        nearest = kinematics.ik_nearest(pose, np.radians(args.near))
        out["nearest"] = None if nearest is None else np.degrees(nearest).tolist()
    print(json.dumps(out))
    if not solutions:  # the JSON still says so (no solutions); the exit code too, as `plan coarse` does
        print(f"cellctl kin ik: ({x:g}, {y:g}, {z:g}) mm with that orientation is out of reach", file=sys.stderr)
        return 1
    return 0
