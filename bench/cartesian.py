"""Straight-line Cartesian moves of the simulated Sawyer (issue 25): how far the hand strays from
the line and how fast it goes, on go_to_cartesian_pose-style cases (a position, a half-turn, a
90 degree turn, a 45 degree tilt, and the script with no arguments: the pose of the SDK's default
joint angles, a 173 degree turn, with those angles as the null-space bias) from the neutral pose.

    .venv/bin/python bench/cartesian.py [--json runs/bench/cartesian.json]

Each case is a CARTESIAN MotionTrajectory with the SDK's default waypoint options (0.6 m/s,
0.6 m/s^2, 1.57 rad/s, 1.57 rad/s^2, joint speed ratio 1.0), run in real physics (not paced).
Reported: the largest distance of the measured right_hand position from the start-goal line, the
measured peak tip speed, and the baseline computed for the same line: the peak tip speed and the
shortest duration the Cartesian limits alone allow (a trapezoid of the path speed within
max_linear/rotational speed and accel; on these short lines the accelerations keep it below
max_linear_speed, and the joint limits can only lower it), and the fastest measured joint speed
as a share of its limit (velocity limit x max_joint_speed_ratio).
The no-argument case turns the long way round (187 degrees: every joint path to the default angles
does); its "allowed" is still the short 173 degree way's, so its share is a lower bound.
A case given as joint angles (no arguments) also reports how far the arm ends from them.
Targets: deviation <= 5 mm; peak >= 80 % of the allowed speed; joint angles within 0.01 rad.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.robot_side.intera import Limb, MotionTrajectory, MotionWaypoint, MotionWaypointOptions  # noqa: E402
from services.robot_side.intera.cartesian import cartesian_bound  # noqa: E402
from services.robot_side.intera.motion import TrajectoryOptions  # noqa: E402
from services.robot_side.kinematics import MOTION_DEFAULT, NEUTRAL, default_kinematics  # noqa: E402
from services.robot_side.sim import SawyerSim  # noqa: E402

_DEFAULT_POSE = default_kinematics().fk(MOTION_DEFAULT)
# (name, position, orientation or None, null-space bias): go_to_cartesian_pose with no arguments
# sends the SDK's default joint angles as a CARTESIAN waypoint, i.e. their FK pose with the angles
# as the bias (sdk/motion.py, as the SDK's _check_cartesian_options does)
CASES = [
    ("position only", (0.6, 0.1, 0.3), None, NEUTRAL),
    ("half-turn", (0.5, -0.2, 0.25), (0.0, 1.0, 0.0, 0.0), NEUTRAL),
    ("90 degree turn", (0.45, 0.35, 0.4), (0.5, 0.5, 0.5, 0.5), NEUTRAL),
    ("45 degree tilt", (0.7, 0.0, 0.2), (0.9239, 0.3827, 0.0, 0.0), NEUTRAL),
    ("no arguments", tuple(_DEFAULT_POSE.position), tuple(_DEFAULT_POSE.orientation), MOTION_DEFAULT),
]


def run_case(target, quat, bias: tuple[float, ...] = NEUTRAL) -> dict:
    sim = SawyerSim(realtime=False)
    try:
        limb = Limb(sim)
        p0, q0 = sim.hand_pose()[0].copy(), sim.hand_pose()[1].copy()
        q1 = np.array(quat if quat is not None else q0, dtype=float)
        opts = MotionWaypointOptions(max_joint_speed_ratio=1.0)
        wp = MotionWaypoint(limb=limb, options=opts)
        wp.set_cartesian_pose({"position": list(target), "orientation": list(q1)}, "right_hand", list(bias))
        traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
        traj.append_waypoint(wp)
        path, speed, joint_speed = [], [], []

        def hook() -> None:
            p, _, v, _ = sim.hand_pose()
            path.append(p.copy())
            speed.append(float(np.linalg.norm(v)))
            joint_speed.append(sim.joint_state().velocities.copy())

        sim.add_step_hook(hook)
        result = traj.send_trajectory(timeout=120)
        goal = np.array(target)
        dist = float(np.linalg.norm(goal - p0))
        line = (goal - p0) / dist
        deviation = max(float(np.linalg.norm(np.cross(p - p0, line))) for p in path)
        angle = 2 * math.acos(min(1.0, abs(float(np.dot(q0, q1 / np.linalg.norm(q1))))))
        duration, allowed = cartesian_bound(dist, angle, opts)
        kin = sim.kin
        limit = kin.velocity * opts.max_joint_speed_ratio
        joint_peak = np.max(np.abs(np.array(joint_speed)), axis=0) / limit
        row = {
            "ok": bool(result),
            "errorId": result.errorId,
            "distance_m": round(dist, 4),
            "turn_rad": round(angle, 3),
            "deviation_mm": round(deviation * 1000, 2),
            "peak_m_s": round(max(speed), 3),
            "allowed_peak_m_s": round(allowed, 3),
            "peak_ratio": round(max(speed) / allowed, 3),
            "duration_s": round(result.trajectory_duration, 2),
            "cartesian_bound_s": round(duration, 2),
            "joint_speed_peak_ratio": round(float(joint_peak.max()), 3),
            "final_error_mm": round(float(np.linalg.norm(sim.hand_pose()[0] - goal)) * 1000, 2),
        }
        if np.linalg.norm(kin.fk(bias).position - goal) < 1e-5:  # given as joint angles: ends on them
            end = np.asarray(limb.joint_ordered_angles()) - np.asarray(bias)
            row["joint_end_error_rad"] = round(float(np.max(np.abs(end))), 4)
        return row
    finally:
        sim.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()
    rows = []
    for name, target, quat, bias in CASES:
        r = {"case": name, **run_case(target, quat, bias)}
        rows.append(r)
        print(
            f"{name:15s} ok={r['ok']} deviation {r['deviation_mm']:.2f} mm, peak {r['peak_m_s']:.3f} m/s of "
            f"{r['allowed_peak_m_s']:.3f} allowed ({100 * r['peak_ratio']:.0f} %), {r['duration_s']:.2f} s "
            f"(Cartesian bound {r['cartesian_bound_s']:.2f} s), fastest joint at "
            f"{100 * r['joint_speed_peak_ratio']:.0f} % of its limit, final error {r['final_error_mm']:.2f} mm"
            + (
                f", {r['joint_end_error_rad']:.4f} rad from its joint angles"
                if "joint_end_error_rad" in r
                else ""
            ),
            flush=True,
        )
    met = all(r["ok"] and r["deviation_mm"] <= 5.0 for r in rows)
    fast = [r["peak_ratio"] >= 0.8 for r in rows]
    ends = all(r.get("joint_end_error_rad", 0.0) <= 0.01 for r in rows)
    print(
        f"deviation <= 5 mm: {'met' if met else 'MISSED'}; peak >= 80 % of allowed: {sum(fast)}/{len(rows)} cases; "
        f"joint angles within 0.01 rad: {'met' if ends else 'MISSED'}"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
