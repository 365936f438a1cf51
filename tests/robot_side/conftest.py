"""Fixtures of the robot-side tests: a fast (not real-time) simulated Sawyer and an Intera `Limb`
on it (`snapshot` / `unchanged`, to check that a refused call moved nothing, are in tests/helpers.py)."""

from __future__ import annotations

from collections.abc import Iterator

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
