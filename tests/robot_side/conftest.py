"""Fixtures of the robot-side tests: a fast (not real-time) simulated Sawyer."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from services.robot_side.sim import SawyerSim


@pytest.fixture
def sim() -> Iterator[SawyerSim]:
    s = SawyerSim(realtime=False)
    yield s
    s.close()
