"""bench/fuzz.py against a real router and robot, tiny: every hostile payload the project's
decoder refuses is counted bad by the robot (exactly), none crashes it or moves the arm."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def test_fuzz_bench_small_run(tmp_path: Path) -> None:
    out = tmp_path / "fuzz.json"
    cmd = [sys.executable, str(ROOT / "bench" / "fuzz.py"), "--count", "300", "--services", "robot",
           "--logs", str(tmp_path / "logs"), "--json", str(out)]  # fmt: skip
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    res = json.loads(out.read_text())
    assert res["sent"] == 300 and res["crashes"] == [] and res["motions"] == 0
    for row in res["rows"]:
        assert row["counted_bad"] == {"robot": row["expect_bad"]}, row
    assert sum(row["expect_bad"] for row in res["rows"]) > 200  # most of them are bad ones
