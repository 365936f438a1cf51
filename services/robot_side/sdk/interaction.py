"""`InteractionOptions` and `InteractionPublisher` of intera_motion_interface, on a simulated arm
that has no interaction (impedance / force) controller.

What the options ask is judged and said plainly (`describe`): maximum stiffness on every axis is
what position control already does, so it is applied as position control; zero stiffness on
some axes (constrained zero-G) leaves the arm free to be pushed there, and in the simulation
nobody pushes it, so it holds where it is (the same motion a real arm left alone makes); a
finite stiffness or a force command needs contact forces the simulation's position controller
cannot regulate, and is refused (not applied) with that message.
"""

from __future__ import annotations

import copy
from typing import Any

from . import messages as m
from .connection import current

AXES = ("x", "y", "z", "roll", "pitch", "yaw")


class InteractionOptions:
    """An InteractionControlCommand message with the SDK's setters and defaults."""

    def __init__(
        self,
        header: Any = None,
        interaction_active: bool = True,
        K_impedance: Any = None,  # noqa: N803
        max_impedance: Any = None,
        interaction_control_mode: Any = None,
        K_nullspace: Any = None,  # noqa: N803
        force_command: Any = None,
        interaction_frame: Any = None,
        endpoint_name: str = "right_hand",
        in_endpoint_frame: bool = False,
        disable_damping_in_force_control: bool = False,
        disable_reference_resetting: bool = False,
        rotations_for_constrained_zeroG: bool = False,
    ) -> None:  # noqa: N803
        self._data = m.InteractionControlCommand()
        self.set_interaction_control_active(interaction_active)
        self.set_K_impedance(K_impedance or [1300.0, 1300.0, 1300.0, 30.0, 30.0, 30.0])
        self.set_max_impedance(max_impedance if max_impedance is not None else [True] * 6)
        self.set_interaction_control_mode(interaction_control_mode or [1] * 6)
        self.set_K_nullspace(K_nullspace or [5.0, 10.0, 5.0, 10.0, 5.0, 10.0, 5.0])
        self.set_force_command(force_command or [0.0] * 6)
        self.set_interaction_frame(interaction_frame or m.Pose(orientation=m.Quaternion(w=1.0)))
        self.set_endpoint_name(endpoint_name)
        self.set_in_endpoint_frame(in_endpoint_frame)
        self.set_disable_damping_in_force_control(disable_damping_in_force_control)
        self.set_disable_reference_resetting(disable_reference_resetting)
        self.set_rotations_for_constrained_zeroG(rotations_for_constrained_zeroG)

    @staticmethod
    def _six(v: Any, kind: type) -> list[Any]:
        vals = [kind(x) for x in (v if isinstance(v, list | tuple) else [v])]
        return vals * 6 if len(vals) == 1 else vals

    def set_interaction_control_active(self, v: bool) -> None:
        self._data.interaction_control_active = bool(v)

    def set_K_impedance(self, v: Any) -> None:  # noqa: N802
        self._data.K_impedance = self._six(v, float)

    def set_max_impedance(self, v: Any) -> None:
        self._data.max_impedance = self._six(v, bool)

    def set_interaction_control_mode(self, v: Any) -> None:
        self._data.interaction_control_mode = self._six(v, int)

    def set_K_nullspace(self, v: Any) -> None:  # noqa: N802
        vals = [float(x) for x in (v if isinstance(v, list | tuple) else [v])]
        self._data.K_nullspace = vals * 7 if len(vals) == 1 else vals

    def set_force_command(self, v: Any) -> None:
        self._data.force_command = self._six(v, float)

    def set_interaction_frame(self, pose: m.Pose) -> None:
        self._data.interaction_frame = copy.deepcopy(pose)

    def set_endpoint_name(self, name: str) -> None:
        self._data.endpoint_name = str(name)

    def set_in_endpoint_frame(self, v: bool) -> None:
        self._data.in_endpoint_frame = bool(v)

    def set_disable_damping_in_force_control(self, v: bool) -> None:
        self._data.disable_damping_in_force_control = bool(v)

    def set_disable_reference_resetting(self, v: bool) -> None:
        self._data.disable_reference_resetting = bool(v)

    def set_rotations_for_constrained_zeroG(self, v: bool) -> None:  # noqa: N802
        self._data.rotations_for_constrained_zeroG = bool(v)

    def to_msg(self) -> m.InteractionControlCommand:
        return copy.deepcopy(self._data)

    def to_dict(self) -> dict[str, Any]:
        return m.message_to_dict(self._data)


def judge(cmd: m.InteractionControlCommand) -> tuple[str, str]:
    """('position' | 'hold' | 'refuse', why) for what the command asks of the arm."""
    if not cmd.interaction_control_active:
        return "position", "interaction control off: position control"
    modes = list(cmd.interaction_control_mode) or [1] * 6
    forced = [AXES[i] for i, md in enumerate(modes) if md != 1]
    if forced:
        return "refuse", (
            f"force control on {', '.join(forced)} needs a force-regulating controller and contact, which the "
            "simulated Sawyer lacks"
        )
    stiff = list(cmd.max_impedance) or [True] * 6
    k = list(cmd.K_impedance) or [0.0] * 6
    free = [AXES[i] for i in range(6) if not stiff[i] and k[i] == 0.0]
    soft = [AXES[i] for i in range(6) if not stiff[i] and k[i] != 0.0]
    if soft:
        return "refuse", (
            f"a finite stiffness on {', '.join(soft)} needs an impedance controller, which the simulated "
            "Sawyer lacks"
        )
    if free:
        return "hold", (
            f"constrained zero-G, free along {', '.join(free)}: the simulated arm has no one to push it, "
            "so it holds where it is (position control)"
        )
    return "position", "maximum stiffness on every axis: the same as position control"


def describe(cmd: m.InteractionControlCommand) -> str:
    return judge(cmd)[1]


class InteractionPublisher:
    """Publishes interaction options: judged and said once (see the module docstring); with a
    rate, repeats until shutdown as the SDK's does."""

    def __init__(self) -> None:
        self.sent = 0

    def send_command(self, msg: Any, pub_rate: float) -> None:
        from . import ros

        cmd = msg.to_msg() if isinstance(msg, InteractionOptions) else msg
        kind, why = judge(cmd)
        text = f"interaction options: {why}" + (
            ": not applied, the arm stays in position control" if kind == "refuse" else ""
        )
        current().note_once(f"interaction:{kind}:{why}", text)
        if kind != "refuse":
            current().call("exit_control_mode")  # position control, holding where the arm is
        self.sent += 1
        if pub_rate and pub_rate > 0:
            rate = ros.Rate(pub_rate)
            try:
                while not ros.is_shutdown():
                    self.sent += 1
                    rate.sleep()
            except ros.ROSInterruptException:
                return

    def send_position_mode_cmd(self) -> None:
        current().call("exit_control_mode")
