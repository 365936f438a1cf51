"""A second operator on a session is refused: the recognizer would window two people as one."""

from __future__ import annotations

import pytest

from tests.helpers import RouterProc, second_instance_refusal


@pytest.mark.slow
def test_a_second_operator_on_a_session_is_refused(router: RouterProc) -> None:
    """Two operators on one session both published observations: the recognizer's window
    interleaved two operators' frames, and neither operator said a word."""
    args = ["-m", "services.operator_side", "--connect", router.endpoint, "--source", "synthetic", "--loop"]
    args += ["--wait-for", "", "--fps", "5"]
    line, text = second_instance_refusal(
        [*args, "--session-id", "dupop"],
        "operator ready",
        "another operator is already alive on session 'dupop'",
        [*args, "--session-id", "dupop2"],
    )
    assert "two operators' frames" in line and "--session-id" in line
    assert "Traceback" not in text
