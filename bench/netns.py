"""The compose topology in network namespaces beside loopback, and real link drops (issue 26).

    .venv/bin/python bench/netns.py                      # all of it; needs root
    .venv/bin/python bench/netns.py --runs 2 --json runs/bench/netns.json   # 5.6 min on two cores, load 4
    .venv/bin/python bench/netns.py --runs 0 --no-impaired   # the link drops alone (~2 min)

Each deployment (tests/deploy/fleet.py) is the router, an observer host and compose's robot and
recognizer commands (deploy/compose.yaml, router address aside), then
compose's operator playing the demo's script (`--script demo --seed 0`, not `--loop`), scored as
`teleop demo` scores (services/demo_report.score over what the observer recorded):

1. loopback (every process in this machine's namespace, router on 127.0.0.1: the baseline) and
   netns (each service on its own host: namespace, veth, bridge) run side by side, their demo
   runs alternating, so both meet the same load; then, on netns alone, while the operator
   holds one action, each --drops entry takes that host's link down for that long: the robot's
   hold (link down -> its watchdog decision), its recovery (link up -> executing again), the
   stale commands it refused, the oldest command it applied after the link returned; for the
   operator, the recognizer's FSM hold, its resume and commands from a partial window;
2. netns + the project's impairment (--impair, default the system test's: 150 ms +- 30 ms and
   5 % loss on the observation and command links): the demo again, a 2 s robot and a 2 s
   operator drop (the kernel here has no netem: the delay and loss are shared/impairment.py's).

Delays are per action segment, from its onset to the robot starting it; "vs loopback" is the
median per-segment difference to phase 1's run with the same seed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.deploy.fleet import Deployment  # noqa: E402
from tests.deploy.netns import Topology, skip_reason  # noqa: E402

HOSTS = ["router", "watch", "robot", "recognizer", "operator"]
SESSION = "default"  # compose's
IMPAIR = (
    "robot/command=latency:150ms,jitter:30ms,loss:0.05;"
    "operator/observation=latency:150ms,jitter:30ms,loss:0.05"
)
HOLD_SCRIPT = "idle:2,stab:900"  # one action held while the links drop (stopped when done)


def say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _deploy(topo: Topology, impair: str) -> Deployment:
    """Router, observer, compose's robot and recognizer on `topo`, not waited for (see _up)."""
    env = {"TELEOP_NET_IMPAIR": impair} if impair else None
    d = Deployment(topo)
    d.start_router()
    d.start_observer([SESSION])
    d.start_compose("robot", env=env)
    d.start_compose("recognizer", env=env)
    return d


def _up(*deployments: Deployment) -> None:
    t0 = time.monotonic()
    for d in deployments:
        d.wait_peers(SESSION, {"robot", "recognizer"}, 600)  # torch loads slowly on a loaded machine
    say(f"  services up in {time.monotonic() - t0:.0f} s")
    time.sleep(0.5)


def _demo(d: Deployment, seed: int, impair: str) -> dict:
    env = {"TELEOP_NET_IMPAIR": impair} if impair else None
    rep = d.run_script("operator", SESSION, "demo", env=env, seed=seed).to_json()
    actions = [s for s in rep["segments"] if s["expected"]]
    run = {
        "seed": seed,
        "ok": rep["ok"],
        "false_commands": rep["false_commands"],
        "right": sum(s["executed"] == [s["expected"]] for s in actions),
        "actions": len(actions),
        "delays_s": [s["delay_s"] for s in actions],
    }
    say(f"  demo seed {seed}: ok {rep['ok']}, delays {run['delays_s']}")
    return run


def _drops(d: Deployment, drops: list[tuple[str, float]], impair: str) -> list[dict]:
    env = {"TELEOP_NET_IMPAIR": impair} if impair else None
    rec = d.recording
    assert rec is not None
    op = d.start_script("operator", SESSION, HOLD_SCRIPT, env=env)
    results = []
    try:
        for host, seconds in drops:
            rec.wait(
                lambda: (s := rec.latest(SESSION, "state")) is not None and s["mode"] == "executing",
                120,
                "the robot executing",
                [op, *d.services.values()],
            )
            time.sleep(3.0)  # settled: the previous drop's recovery is over
            if host == "robot":
                r = d.robot_drop(SESSION, "robot", seconds)
            else:
                r = d.operator_drop(SESSION, "operator", seconds, "stab")
                c = r.pop("console") or {}
                r["console_recognition_stale"] = (c.get("recognition") or {}).get("stale")
                r["console_robot_stale"] = (c.get("robot") or {}).get("stale")
            r["host"] = host
            r["alive"] = {name: p.poll() is None for name, p in d.services.items()}
            results.append(r)
            say(f"  {host} link down {seconds:g} s: {r}")
    finally:
        op.stop()
        d.services.pop("operator", None)
    return results


def _vs(base: list[dict], other: list[dict]) -> float | None:
    diffs = [
        b - a
        for ra, rb in zip(base, other, strict=False)
        for a, b in zip(ra["delays_s"], rb["delays_s"], strict=False)
        if a is not None and b is not None
    ]
    return round(statistics.median(diffs), 3) if diffs else None


def _table(res: dict) -> str:
    lines = ["phase              | right | false | delays (s)                     | median | vs loopback"]
    for phase in ("loopback", "netns", "netns_impaired"):
        for run in res.get(phase, {}).get("demo", []):
            ds = [d for d in run["delays_s"] if d is not None]
            lines.append(
                f"{phase:18s} | {run['right']}/{run['actions']}   | {run['false_commands']:5d} | "
                f"{', '.join(f'{d:.2f}' for d in run['delays_s'] if d is not None):30s} | "
                f"{statistics.median(ds) if ds else float('nan'):6.2f} | "
                + ("-" if phase == "loopback" else f"{res.get(phase + '_vs_loopback_s')}")
            )
    lines.append("")
    lines.append(
        "phase              | link          | hold_s | recovery_s | stale | oldest applied | fsm hold / resume"
    )
    for phase in ("netns", "netns_impaired"):
        for r in res.get(phase, {}).get("drops", []):
            if r["host"] == "robot":
                lines.append(
                    f"{phase:18s} | robot {r['link_down_s']:5.1f} s  | {r['hold_s'] if r['hold_s'] is not None else '-':>6} "
                    f"| {r['recovery_s']:10.2f} | {r['stale']:5d} | {r['max_applied_age_s']!s:>14} |"
                )
            else:
                lines.append(
                    f"{phase:18s} | operator {r['link_down_s']:3.1f} s | {'':6} | {'':10} | {'':5} | {'':14} | "
                    f"{r['fsm_hold_s']} / {r['resume_s']} (partial-window commands {r['partial_window_commands']})"
                )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--runs",
        type=int,
        default=1,
        help="demo runs per phase, seeds 0.. (0: no demo, no loopback; default: 1)",
    )
    ap.add_argument(
        "--drops",
        default="robot:0.5,robot:2,robot:5,robot:10,operator:2",
        help="HOST:SECONDS,... link drops in the netns phase (default: %(default)s)",
    )
    ap.add_argument("--impair", default=IMPAIR, help="impairment of phase 3 (default: the system test's)")
    ap.add_argument("--no-impaired", action="store_true", help="skip phase 3")
    ap.add_argument("--json", type=Path, default=None, help="write every figure here")
    args = ap.parse_args()
    if args.runs < 0:
        ap.error(f"--runs must be >= 0, got {args.runs}")
    reason = skip_reason()
    if reason is not None:
        print(f"bench/netns.py: {reason}", file=sys.stderr)
        return 2
    try:
        drops = [(h, float(s)) for h, s in (item.split(":") for item in args.drops.split(",") if item)]
    except ValueError:
        ap.error(f"--drops: expected HOST:SECONDS,..., got {args.drops!r}")
    for host, _ in drops:
        if host not in ("robot", "operator"):
            ap.error(f"--drops: host {host!r} is neither robot nor operator")
    res: dict = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "args": vars(args) | {"json": str(args.json)},
        "load_start": [round(x, 2) for x in os.getloadavg()],
    }
    t0 = time.monotonic()
    # Loopback and netns deployments run side by side and their demo runs alternate, so that
    # both meet the same machine load (two cores shared with whatever else runs).
    with contextlib.ExitStack() as stack:
        say("netns" + (" and loopback" if args.runs else "") + " deployments:")
        ns = stack.enter_context(Topology(HOSTS))
        deployments = {"netns": _deploy(ns, "")}
        if args.runs:
            lo = stack.enter_context(Topology(HOSTS, loopback=True))
            deployments["loopback"] = _deploy(lo, "")
        _up(*deployments.values())  # all start at once
        for phase in deployments:
            res[phase] = {"demo": []}
        for seed in range(args.runs):
            order = ["loopback", "netns"] if seed % 2 == 0 else ["netns", "loopback"]
            for phase in order:
                say(f" {phase}:")
                res[phase]["demo"].append(_demo(deployments[phase], seed, ""))
        if args.runs:
            lo.close()  # the drops run alone
        if drops:
            say("netns link drops:")
            res["netns"]["drops"] = _drops(deployments["netns"], drops, "")
    if not args.no_impaired:
        say(f"netns with the impairment {args.impair!r}:")
        with Topology(HOSTS) as ns:
            d = _deploy(ns, args.impair)
            _up(d)
            res["netns_impaired"] = {"demo": [_demo(d, seed, args.impair) for seed in range(args.runs)]}
            res["netns_impaired"]["drops"] = _drops(d, [("robot", 2.0), ("operator", 2.0)], args.impair)
    base = res.get("loopback", {}).get("demo", [])
    res["netns_vs_loopback_s"] = _vs(base, res["netns"]["demo"])
    if "netns_impaired" in res:
        res["netns_impaired_vs_loopback_s"] = _vs(base, res["netns_impaired"]["demo"])
    res["wall_s"] = round(time.monotonic() - t0, 1)
    res["load_end"] = [round(x, 2) for x in os.getloadavg()]
    print(_table(res))
    print(f"load average (1, 5, 15 min) at the start {res['load_start']}, at the end {res['load_end']}")
    print(f"netns vs loopback (median per-segment delay difference): {res['netns_vs_loopback_s']} s")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
