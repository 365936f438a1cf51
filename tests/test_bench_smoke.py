"""Each benchmark still runs: tiny arguments, rc 0 and its summary line (no figure is judged).

The benches are not part of `make test` otherwise, so an API change could break one unnoticed.
bench/perception.py (models, ~1 min) and bench/e2e.py (a whole demo a run) are left out.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.mark.parametrize(
    "bench, args, expect",
    [
        ("transport.py", ["--n", "40", "--rounds", "2", "--warmup", "5"], "p50 ratio"),
        ("transport_stages.py", ["--n", "30", "--warmup", "5"], "codec (2 encodes + 2 decodes)"),
        ("gnn.py", ["--steps", "5", "--warmup", "2"], "continual"),
        ("robot.py", ["--sim-s", "1", "--frames", "2", "--json", "{tmp}/robot.json"], "real time"),
        (
            "recognition.py",
            ["--scripts", "1", "--lead-in", "0.5,1", "--min-frames", "12", "--hold-frames", "8"],
            "hold after 8",
        ),
    ],
)
def test_bench_runs(bench: str, args: list[str], expect: str, tmp_path: Path) -> None:
    cmd = [sys.executable, str(ROOT / "bench" / bench), *(a.format(tmp=tmp_path) for a in args)]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    assert expect in out.stdout, out.stdout[-2000:]
