"""Fixtures of the perception tests: perceivers on the colour backend (fast, no weights) and photo frames."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from services.recognizer.perception.perceiver import Perceiver
from services.recognizer.perception.photo_stream import PhotoFrame, operator_frame
from services.recognizer.perception.settings import PerceptionSettings


@pytest.fixture
def color_perceiver() -> Iterator[Perceiver]:
    with Perceiver(PerceptionSettings(backend="color")) as p:
        yield p


@pytest.fixture(scope="session")
def photo() -> PhotoFrame:
    return operator_frame()
