"""A second operator on a session is refused: the recognizer would window two people as one."""

from __future__ import annotations

import pytest

from tests.conftest import RouterProc, output_of, spawn, stop_proc, wait_for_line


@pytest.mark.slow
def test_a_second_operator_on_a_session_is_refused(router: RouterProc) -> None:
    """Two operators on one session both published observations: the recognizer's window
    interleaved two operators' frames, and neither operator said a word."""
    args = ["-m", "services.operator_side", "--connect", router.endpoint, "--source", "synthetic", "--loop"]
    args += ["--wait-for", "", "--fps", "5"]
    first = spawn([*args, "--session-id", "dupop"])
    second = None
    try:
        wait_for_line(first, "operator ready", timeout=30)
        second = spawn([*args, "--session-id", "dupop"])
        line = wait_for_line(second, "another operator is already alive on session 'dupop'", timeout=30)
        assert "two operators' frames" in line and "--session-id" in line
        assert second.wait(10) == 2
        assert "Traceback" not in output_of(second)
        assert first.poll() is None  # the one streaming goes on
        other = spawn([*args, "--session-id", "dupop2"])
        try:
            wait_for_line(other, "operator ready", timeout=30)  # another session is no duplicate
        finally:
            stop_proc(other)
    finally:
        stop_proc(first)
        if second is not None:
            stop_proc(second)
