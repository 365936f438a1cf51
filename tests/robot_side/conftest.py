"""Fixtures of the robot-side tests: a fast (not real-time) simulated Sawyer, an Intera `Limb` on
it, and a snapshot of its controller to check that a refused call moved nothing."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from services.robot_side.intera import Limb
from services.robot_side.sim import SawyerSim


@pytest.fixture
def sim() -> Iterator[SawyerSim]:
    s = SawyerSim(realtime=False)
    yield s
    s.close()


@pytest.fixture
def limb(sim) -> Limb:
    return Limb(sim)


def snapshot(sim: SawyerSim) -> tuple:
    """The controller's setpoint (copied), its motion and the sim time."""
    q, qd = sim.setpoint()
    return q.copy(), qd.copy(), sim.motion, sim.sim_time


def unchanged(sim: SawyerSim, snap: tuple) -> bool:
    """Whether nothing moved since `snapshot`: same setpoint, same motion, no step taken."""
    q, qd, motion, t = snap
    q2, qd2 = sim.setpoint()
    return np.array_equal(q, q2) and np.array_equal(qd, qd2) and sim.motion is motion and sim.sim_time == t
