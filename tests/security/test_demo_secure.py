"""`teleop demo --secure`: the whole demo over mutual TLS with the router's ACL, the same verdict
as the plain demo (tests/system/test_demo_lifecycle.py runs this script in plain mode)."""

from __future__ import annotations

from pathlib import Path

import pytest

from services import demo

pytestmark = pytest.mark.slow


def test_the_secure_demo_passes_like_the_plain_one(tmp_path: Path) -> None:
    summary, out = demo.run_json(
        ["--secure", "--script", "idle:3,stab:5,idle:3", "--log-dir", str(tmp_path)], timeout=300
    )
    assert summary is not None, out.stderr[-3000:]
    assert "error" not in summary, summary["error"]
    assert summary["ok"] is True and out.returncode == 0, out.stderr[-3000:]
    assert [s["executed"] for s in summary["segments"]] == [[], ["stab"], []]
    assert "demo: router tls/127.0.0.1:" in out.stderr
    assert "secure mode: mutual TLS" in (tmp_path / "router.log").read_text()
    # every service joined with its own certificate, none was refused or denied its start
    for name in ("robot", "recognizer", "operator"):
        text = (tmp_path / f"{name}.log").read_text()
        assert "not reachable" not in text, text[-2000:]
