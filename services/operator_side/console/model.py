"""What the operator console shows, computed from the latest messages: no network, no web server.

The console server feeds this model every Observation, Recognition, RobotState, CameraFrame and
Heartbeat it receives and every liveliness change, and asks it for a `snapshot()` (a JSON-ready
dict) at the page's refresh rate. Keeping the decisions here (which cue to show, the FSM's text,
what counts as offline, which latencies are measured and how) makes them testable with
hand-built messages and keeps the page's JavaScript a plain renderer.

    model = ConsoleModel(node_names=NODE_NAMES, edges=FRAME_LAYOUT.edges)
    model.on_recognition(rec)
    model.snapshot()["cue"]   # {"phase": "get_ready", "seconds_left": 1.2, "text": "get ready ...", ...}

The recognition cue answers the paper's open problem ("the operator is unaware of when action
recognition begins"): `offline` (nothing counts: no recognizer, no fresh output, or a full
window that cannot be classified, e.g. the operator left the view), `get_ready` (the moving
window is filling; seconds left = (1 - fill) * window_size / fps, fps = the source rate the
recognizer measures), `recognising` (the window is full and classified: what the operator does
now counts).

Latencies, each labelled with what it measures:
- capture -> recognition: Recognition.time - Recognition.frame_time (same clock on loopback).
- recognition -> robot start: from the Recognition in which the FSM first reports "executing X"
  to RobotState.started_time of the trajectory X that follows it.
- round trip: console -> robot API query -> reply, timed by the console (`on_round_trip`).
- stop/resume applied: publish -> first RobotState received whose mode shows it ("stopped" after
  stop, anything else after resume; only a stop latches "stopped": the console's, or stop_trajectory over the robot's API during a commanded action). The mode is the
  acknowledgement (RobotState's last_command_id / last_command_origin name the last command
  applied from any origin, and the recognizer's 10 Hz commands overwrite an operator's at once).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from services.operator_side.settings import FEEDBACK_STALE_S
from shared.schemas import CameraFrame, Heartbeat, Observation, Recognition, RobotState

# A stream older than this is shown as stale (the operator's status line uses the same); a
# service silent for this long counts as offline even if its liveliness token has not been
# withdrawn yet (a hung process keeps its token).
STALE_S = FEEDBACK_STALE_S
HEARTBEAT_OFFLINE_S = 3.0
SERVICES: tuple[str, ...] = ("router", "recognizer", "robot")


def _finite_or_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _ms(seconds: float | None) -> float | None:
    # finite in, but a difference of two extreme finite times can overflow: the page's JSON has
    # no infinity (the feed used to die on it, silently, for every page)
    return None if seconds is None else _finite_or_none(round(seconds * 1e3, 1))


def fsm_text(rec: Recognition) -> str:
    """The FSM state in words: idle, confirming X (n/K), executing X, hold: why."""
    state = rec.fsm_state
    if state == "confirming":
        return f"confirming {rec.fsm_action} ({rec.fsm_count}/{rec.fsm_needed})"
    if state == "executing":
        return f"executing {rec.fsm_action}"
    if state == "hold":
        return f"hold: {rec.fsm_reason}" if rec.fsm_reason else "hold"
    return state


def _box_score(obs: Observation) -> float | None:
    """The object node's confidence (the box's detector score), or None when there is none."""
    conf = obs.confidence
    if obs.object_box is None or conf is None or len(conf) < len(obs.nodes):
        return None
    score = float(np.asarray(conf, dtype=np.float64)[len(obs.nodes) - 1])
    return round(score, 3) if np.isfinite(score) else None


def cue_of(rec: Recognition | None, recognizer_online: bool, age_s: float | None) -> dict[str, object]:
    """The recognition cue: does what the operator does now count?"""
    if rec is None or not recognizer_online or age_s is None or age_s > STALE_S:
        why = "recognizer offline" if not recognizer_online else "no recognition yet"
        if rec is not None and recognizer_online:
            why = f"no recognition for {age_s:.0f} s"
        return {"phase": "offline", "fill": 0.0, "seconds_left": None, "text": f"{why}: nothing counts yet"}
    if rec.label is None and rec.window_fill >= rec.ready_fill:
        # A full (or ready: RecognizerSettings.min_frames) window without a label cannot be classified (the operator left the view, the
        # shoulder or the wrist is lost): no countdown, nothing will start by itself. The
        # recognition's reason is the window's own ("left shoulder missing").
        why = rec.fsm_reason or "operator out of view?"
        return {
            "phase": "offline",
            "fill": 1.0,
            "seconds_left": None,
            "text": f"not recognising: the window cannot be classified ({why})",
        }
    if rec.label is None:
        left = max(0.0, (rec.ready_fill - rec.window_fill) * rec.window_size / rec.fps)
        reason = f" ({rec.fsm_reason})" if rec.fsm_reason else ""
        return {
            "phase": "get_ready",
            "fill": round(rec.window_fill, 3),
            "seconds_left": _finite_or_none(round(left, 2)),
            "text": f"get ready: recognition starts in {left:.1f} s{reason}",
        }
    if rec.unsure:
        # The unfamiliar-motion gate held this window (docs/model.md): whatever the label says,
        # nothing counts toward a command, and the operator should see that, not the label.
        return {
            "phase": "unsure",
            "fill": 1.0,
            "seconds_left": 0.0,
            "text": "unsure: this motion does not look like a trained action, so it does not count",
        }
    return {
        "phase": "recognising",
        "fill": 1.0,
        "seconds_left": 0.0,
        "text": "recognising: your actions count",
    }


@dataclass
class ControlRecord:
    """A stop/resume the console sent, and when the robot state first showed it applied."""

    action: str
    command_id: int
    sent_time: float
    ack_time: float | None = None


@dataclass
class ConsoleModel:
    node_names: Sequence[str]
    edges: Sequence[tuple[int, int]]
    clock: Callable[[], float] = time.time
    observation: Observation | None = None
    recognition: Recognition | None = None
    state: RobotState | None = None
    camera_seq: int = -1
    camera_frames: int = 0
    frames: int = 0
    peers: set[str] = field(default_factory=set)
    heartbeats: dict[str, Heartbeat] = field(default_factory=dict)
    heartbeat_seen: dict[str, float] = field(default_factory=dict)
    control: ControlRecord | None = None
    round_trip_s: float | None = None
    round_trip_time: float | None = None
    _received: dict[str, float] = field(default_factory=dict)
    _pending_start: tuple[str, float] | None = None
    _executing: str | None = None  # the action the FSM last decided to execute (kept while confirming)
    _rec_to_start_s: float | None = None
    _rec_to_start_action: str | None = None

    def now(self) -> float:
        return self.clock()

    # ingest ---------------------------------------------------------------------------------
    def on_observation(self, obs: Observation) -> None:
        self.observation = obs
        self._received["observation"] = self.now()

    def on_frame(self) -> None:
        self.frames += 1
        self._received["frame"] = self.now()

    def on_recognition(self, rec: Recognition) -> None:
        # A decision is a change of the executed action. While executing, a single disagreeing
        # frame shows "confirming idle (1/5)" and then "executing X" again: no new decision (it
        # used to restart the timer, which then matched the preset's next repeat, seconds later).
        if rec.fsm_state == "executing" and rec.fsm_action:
            if rec.fsm_action != self._executing:
                self._pending_start = (rec.fsm_action, rec.time)
            self._executing = rec.fsm_action
        elif rec.fsm_state in ("idle", "hold") or (
            rec.fsm_state == "confirming" and rec.fsm_action == self._executing
        ):
            # the FSM confirms only an action it is not executing: this one was stopped (a hold
            # by the service's ticker after a gap publishes no recognition of its own)
            self._executing = None
        self.recognition = rec
        self._received["recognition"] = self.now()

    def on_state(self, st: RobotState) -> None:
        self.state = st
        self._received["state"] = self.now()
        pending = self._pending_start
        if (
            pending is not None
            and st.executing == pending[0]
            and st.started_time is not None
            and st.started_time >= pending[1] - 0.05  # the trajectory this decision started
        ):
            self._rec_to_start_s = max(0.0, st.started_time - pending[1])
            self._rec_to_start_action = pending[0]
            self._pending_start = None
        c = self.control
        if c is not None and c.ack_time is None and (st.mode == "stopped") == (c.action == "stop"):
            c.ack_time = self.now()

    def on_camera(self, cam: CameraFrame) -> None:
        self.camera_seq = cam.seq
        self.camera_frames += 1
        self._received["camera"] = self.now()

    def on_heartbeat(self, hb: Heartbeat) -> None:
        self.heartbeats[hb.service] = hb
        self.heartbeat_seen[hb.service] = self.now()

    def on_peer(self, service: str, alive: bool) -> None:
        if alive:
            self.peers.add(service)
        else:
            self.peers.discard(service)

    def on_control_sent(self, action: str, command_id: int, sent_time: float) -> None:
        self.control = ControlRecord(action, command_id, sent_time)

    def on_round_trip(self, seconds: float | None) -> None:
        self.round_trip_s = seconds
        self.round_trip_time = self.now()

    # derived --------------------------------------------------------------------------------
    def age(self, what: str) -> float | None:
        t = self._received.get(what)
        return None if t is None else max(0.0, self.now() - t)

    def stale(self, what: str) -> bool:
        """Nothing received for longer than STALE_S (the page fades the panel and says so)."""
        age = self.age(what)
        return age is None or age > STALE_S

    def online(self, service: str) -> bool:
        """Liveliness token present and, once heartbeats were seen, not silent for long."""
        if service not in self.peers:
            return False
        seen = self.heartbeat_seen.get(service)
        return seen is None or self.now() - seen < HEARTBEAT_OFFLINE_S

    def _services(self) -> dict[str, dict[str, object]]:
        out: dict[str, dict[str, object]] = {}
        for name in SERVICES:
            seen = self.heartbeat_seen.get(name)
            out[name] = {
                "online": self.online(name),
                "heartbeat_age_s": None if seen is None else round(self.now() - seen, 2),
            }
        return out

    def _skeleton(self) -> dict[str, object] | None:
        obs = self.observation
        if obs is None:
            return None
        nodes = [
            None if not (np.isfinite(x) and np.isfinite(y)) else [round(float(x), 4), round(float(y), 4)]
            for x, y in np.asarray(obs.nodes, dtype=np.float64)
        ]
        return {
            "seq": obs.seq,
            "source": obs.source,
            "nodes": nodes,
            "box": list(obs.object_box) if obs.object_box is not None else None,
            # the detector's score of that box; the object node is null when perception did not
            # trust it (object_min_confidence): the box is then drawn dashed with its score
            "box_score": _box_score(obs),
            "age_s": self.age("observation"),
            "truth": obs.truth,
        }

    def _recognition(self) -> dict[str, object] | None:
        rec = self.recognition
        if rec is None:
            return None
        probs = None
        if rec.probabilities is not None:
            probs = [_finite_or_none(round(float(p), 4)) for p in rec.probabilities]
        return {
            "seq": rec.seq,
            "label": rec.label,
            "confidence": round(rec.confidence, 4),
            "window_fill": round(rec.window_fill, 3),  # no label and >= ready_fill: not classifiable
            "ready_fill": round(rec.ready_fill, 3),
            "unsure": rec.unsure,  # the gate held it: the label does not count
            "familiarity": None if rec.familiarity is None else _finite_or_none(round(rec.familiarity, 2)),
            "classes": list(rec.classes),
            "probabilities": probs,
            "age_s": self.age("recognition"),
            "stale": self.stale("recognition"),  # the label, the bars and the FSM alike
        }

    def _fsm(self) -> dict[str, object] | None:
        rec = self.recognition
        if rec is None:
            return None
        return {
            "state": rec.fsm_state,
            "action": rec.fsm_action,
            "count": rec.fsm_count,
            "needed": rec.fsm_needed,
            "reason": rec.fsm_reason,
            "text": fsm_text(rec),
        }

    def _robot(self) -> dict[str, object] | None:
        st = self.state
        if st is None:
            return None
        return {
            "mode": st.mode,
            "executing": st.executing,
            "progress": round(st.progress, 4),
            "endpoint": [round(float(v), 4) for v in st.endpoint_position],
            "time": st.time,
            "last_command_id": st.last_command_id,
            "last_command_origin": st.last_command_origin,
            "stopped_by_operator": st.mode
            == "stopped",  # the console's stop (or an API stop_trajectory) latches it
            "camera_frames": self.camera_frames,
            "camera_seq": self.camera_seq,
            "age_s": self.age("state"),
            # a robot that went away leaves its last mode, progress and image on the page
            "stale": not self.online("robot") or self.stale("state"),
            "camera_age_s": self.age("camera"),
            "camera_stale": not self.online("robot") or self.stale("camera"),
        }

    def _latency(self) -> dict[str, object]:
        rec = self.recognition
        cap = None if rec is None else max(0.0, rec.time - rec.frame_time)
        c = self.control
        ack = None if c is None or c.ack_time is None else c.ack_time - c.sent_time
        return {
            "capture_to_recognition_ms": _ms(cap),
            "recognition_to_robot_start_ms": _ms(self._rec_to_start_s),
            "recognition_to_robot_start_action": self._rec_to_start_action,
            "robot_api_round_trip_ms": _ms(self.round_trip_s),
            "control_ack_ms": _ms(ack),
        }

    def _control(self) -> dict[str, object] | None:
        c = self.control
        if c is None:
            return None
        return {"action": c.action, "command_id": c.command_id, "acked": c.ack_time is not None}

    def snapshot(self) -> dict[str, object]:
        """Everything the page shows, as one JSON-ready dict."""
        rec_age = self.age("recognition")
        return {
            "type": "state",
            "time": self.now(),
            "services": self._services(),
            "cue": cue_of(self.recognition, self.online("recognizer"), rec_age),
            "skeleton": self._skeleton(),
            "recognition": self._recognition(),
            "fsm": self._fsm(),
            "robot": self._robot(),
            "latency": self._latency(),
            "control": self._control(),
            "operator_frames": self.frames,
        }

    def hello(self, session: str) -> dict[str, object]:
        """Sent once per page connection: the graph layout the skeleton is drawn with."""
        return {
            "type": "hello",
            "session": session,
            "nodes": list(self.node_names),
            "edges": [list(e) for e in self.edges],
            "object_node": len(self.node_names) - 1,
            "stale_s": STALE_S,
        }
