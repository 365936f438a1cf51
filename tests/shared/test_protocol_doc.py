"""docs/protocol.md stays true: every field is documented, and its third-party client works."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from shared.schemas import ALL_MESSAGES
from tests.helpers import ROOT, RouterProc, spawn, stop_proc, wait_for_line

DOC = (ROOT / "docs" / "protocol.md").read_text()


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.__name__)
def test_every_field_is_documented(cls) -> None:
    section = DOC.split(f"`{cls.SCHEMA}`", 1)
    assert len(section) == 2, f"{cls.SCHEMA} has no section"
    body = section[1].split("\n### ", 1)[0]
    for name, field in cls.model_fields.items():
        assert f"| `{name}` |" in body, f"{cls.__name__}.{name} missing from docs/protocol.md"
        row = body.split(f"| `{name}` |", 1)[1].split("\n", 1)[0]
        for value in _literal_values(field.annotation):  # e.g. 'resume' was missing from action
            assert repr(value) in row, f"{cls.__name__}.{name}: {value!r} missing from its row"


def _literal_values(annotation: object) -> list[object]:
    import typing

    if typing.get_origin(annotation) is typing.Literal:
        return list(typing.get_args(annotation))
    return [v for a in typing.get_args(annotation) for v in _literal_values(a)]


def test_every_stream_is_documented() -> None:
    from shared import keys

    for stream in keys.STREAMS:
        assert f"teleop/<s>/{stream}`" in DOC, stream


@pytest.mark.slow
def test_third_party_client_snippet_drives_the_robot(router: RouterProc) -> None:
    code = re.search(r"## A third-party client.*?```python\n(.*?)```", DOC, re.S).group(1)
    code = code.replace("tcp/127.0.0.1:7447", router.endpoint)
    robot = spawn(["-m", "services.cli", "robot", "--connect", router.endpoint, "--session-id", "default"])
    try:
        wait_for_line(robot, "robot ready", timeout=60)
        out = subprocess.run(
            [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=30
        )
        assert out.returncode == 0, out.stderr
        lines = out.stdout.splitlines()
        assert lines, "the snippet received no robot state"
        assert any(" stab " in f" {ln} " for ln in lines), lines[-5:]
    finally:
        stop_proc(robot)
