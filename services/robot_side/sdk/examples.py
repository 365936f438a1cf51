"""The library parts of intera_examples the example scripts import, written for intera-run:
`JointRecorder` (the joint_recorder example's CSV writer), the joint-springs example's
parameters, and a dynamic_reconfigure `Server` that serves their defaults."""

from __future__ import annotations

from typing import Any

from .connection import current

# The joint_torque_springs example's dynamic_reconfigure defaults (SawyerJointSpringsExample.cfg).
SPRING_STIFFNESS = (10.0, 15.0, 5.0, 5.0, 3.0, 2.0, 1.5)  # Nm/rad
DAMPING = (0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1)  # Nm s/rad


def joint_springs_defaults() -> dict[str, float]:
    d: dict[str, float] = {}
    for i, (k, c) in enumerate(zip(SPRING_STIFFNESS, DAMPING, strict=True)):
        d[f"j{i}_spring_stiffness"] = k
        d[f"j{i}_damping_coefficient"] = c
    return d


class ReconfigureServer:
    """dynamic_reconfigure.server.Server: the config's defaults, passed once through the callback
    (nothing can reconfigure them at run time here)."""

    def __init__(self, config_type: Any, callback: Any = None, **_: Any) -> None:
        config = dict(getattr(config_type, "defaults", {}))
        self.config = callback(config, 0) if callback is not None else config
        current().note_once(
            "reconfigure", "dynamic_reconfigure: the defaults are served; nothing reconfigures them"
        )

    def update_configuration(self, changes: dict[str, Any]) -> dict[str, Any]:
        self.config.update(changes)
        return self.config


class JointRecorder:
    """Writes time and the arm's joint angles at `rate` Hz to a CSV file until shutdown, in the
    joint_recorder example's format (header `time,right_j0,...,right_j6,`; no gripper column: the
    simulated Sawyer has none)."""

    def __init__(self, filename: str, rate: float, side: str = "right") -> None:
        import intera_interface
        import rospy

        self._filename = filename
        self._rate = rospy.Rate(rate)
        self._start_time = rospy.get_time()
        self._done = False
        self._limb = intera_interface.Limb(side)
        self.has_gripper = False
        current().note_once("gripper", "the simulated Sawyer has no gripper (a fork is fixed in its hand)")

    def _time_stamp(self) -> float:
        import rospy

        return rospy.get_time() - self._start_time

    def stop(self) -> None:
        self._done = True

    def done(self) -> bool:
        import rospy

        if rospy.is_shutdown():
            self.stop()
        return self._done

    def record(self) -> None:
        import rospy

        if not self._filename:
            return
        names = self._limb.joint_names()
        with open(self._filename, "w") as f:
            f.write("time," + ",".join(names) + ",\n")
            while not self.done():
                angles = self._limb.joint_angles()
                f.write(f"{self._time_stamp():f}," + ",".join(str(angles[n]) for n in names) + ",\n")
                try:
                    self._rate.sleep()
                except rospy.ROSInterruptException:
                    break
