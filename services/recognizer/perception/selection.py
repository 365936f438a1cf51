"""Which of the detector's boxes is the object node: a one-object tracker over detections.

The detector returns every box that scores `conf` or more; taking the top score made the node
jump to whatever scored highest in that frame -- a phantom on the operator's face or clothes, a
yellow distractor -- and back (issue 24). `BoxSelector.update(boxes, t, pose_nodes)` keeps one
track instead and applies these rules, each of which can be switched off to measure it
(`bench/box_selection.py`, docs/perception.md):

1. **size** (`select_max_area`): a box covering more of the image than a sponge on the table
   can is dropped (the synthetic sponges cover at most ~12 % of a 640x480 frame).
2. **table** (`select_above_shoulders`): with a person found, a box whose centre lies above the
   shoulder line by more than that many shoulder widths is dropped: the sponge lies on the table,
   in front of and below the operator's shoulders; above them is the head.
3. **track**: with a live track, the box nearest to it (within the gate below) is chosen, not
   the top score.
4. **hand**: without a track, of the boxes scoring within `hand_prior` (0.1) of the best, the
   one nearest the index finger: the sponge is what the hand works on.
5. **jump gate** (`select_max_speed`, `select_confirm`): a box further from the node's track
   than the object can move in the time since it was last seen (speed x dt + half the box's
   diagonal) starts a track of its own, which cannot become the node until `select_confirm`
   detections have matched it: meanwhile the node stays where it was, so a phantom that
   flickers in a single detection never moves it. Without a node (the start, or the track was
   missed by 3 detections in a row) the best box is taken at once. A track missed by a
   detection keeps its last box as the node for `select_coast_s` (0.25 s, the reuse limit of a
   detection).

Costs microseconds a detection (a handful of boxes), nothing on frames that reuse a detection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.recognizer.perception.detector.backends import Box

# node indices of the 7 pose nodes (actions.md): 0 left shoulder, 1 right shoulder, 5 index finger
L_SHOULDER, R_SHOULDER, INDEX = 0, 1, 5


@dataclass(frozen=True)
class SelectionConfig:
    """The rules' parameters; `rules` names the ones on (all by default)."""

    max_area: float = 0.2  # fraction of the image
    above_shoulders: float = 0.25  # shoulder widths above the shoulder line
    max_speed: float = 1.5  # image widths (normalised units) per second
    confirm: int = 2  # detections in a row that must agree before a jump or a new track is taken
    coast_s: float = 0.25  # an unseen track's last box stands in this long (it is forgotten after 3 misses)
    hand_prior: float = 0.1  # score margin within which the box nearest the hand wins (no track)
    rules: frozenset[str] = frozenset({"size", "table", "track", "hand", "jump"})

    def __post_init__(self) -> None:
        unknown = set(self.rules) - RULES
        if unknown:
            raise ValueError(f"unknown box-selection rule(s) {sorted(unknown)}: one of {sorted(RULES)}")
        if self.confirm < 1:
            raise ValueError(f"confirm must be at least 1, got {self.confirm}")


RULES = frozenset({"size", "table", "track", "hand", "jump"})


@dataclass
class SelectionStats:
    """What the rules did, counted over a selector's life (logged, and what the bench reports)."""

    detections: int = 0
    dropped_size: int = 0
    dropped_table: int = 0
    not_top: int = 0  # detections where the chosen box was not the top score
    held: int = 0  # detections where a better-scoring box lay where a jump awaits confirmation
    coasted: int = 0  # detections where the chosen track was not seen and its last box stood in
    switches: int = 0  # the node moved to another track
    by_rule: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, int]:
        return {k: v for k, v in self.__dict__.items() if k != "by_rule"}


def _dist(a: Box, b: Box) -> float:
    (ax, ay), (bx, by) = a.center, b.center
    return math.hypot(ax - bx, ay - by)


@dataclass
class _Track:
    """One place where boxes keep appearing: its last box and how steadily and how well it is seen."""

    id: int
    box: Box
    seen: float  # time of the last detection that matched it
    hits: int = 1  # detections that matched it
    presence: float = 0.0  # running mean of "matched" over the detections since it began
    score: float = 0.0  # running mean of its boxes' scores
    matched: bool = True  # matched by the latest detection
    misses: int = 0  # detections in a row that did not match it


class BoxSelector:
    """Tracks over detections; `update` returns the box that is the object node (or None)."""

    #: weight of the newest detection in a track's running means
    ALPHA = 0.35
    #: a track must beat the chosen one's quality by this much to take over (hysteresis)
    SWITCH_MARGIN = 0.1
    #: the hand prior counts for boxes whose centre is this close to the index finger
    HAND_RADIUS = 0.12
    #: a track missed by this many detections in a row is forgotten
    MAX_MISSES = 3

    def __init__(self, config: SelectionConfig | None = None) -> None:
        self.config = config or SelectionConfig()
        self.stats = SelectionStats()
        self._tracks: list[_Track] = []
        self._chosen: int | None = None  # id of the track that is the node
        self._next_id = 0

    def reset(self) -> None:
        """Forget every track (a new stream)."""
        self._tracks, self._chosen = [], None

    @property
    def track(self) -> Box | None:
        """The chosen track's last box."""
        t = self._by_id(self._chosen)
        return t.box if t is not None else None

    def _by_id(self, ident: int | None) -> _Track | None:
        return next((t for t in self._tracks if t.id == ident), None)

    # ------------------------------------------------------------------ rules

    def plausible(self, boxes: list[Box], pose_nodes: np.ndarray | None) -> list[Box]:
        """The boxes the size and table rules let through."""
        cfg, out = self.config, []
        shoulders = None
        if pose_nodes is not None and "table" in cfg.rules:
            ls, rs = pose_nodes[L_SHOULDER], pose_nodes[R_SHOULDER]
            if np.isfinite(ls).all() and np.isfinite(rs).all():
                width = float(abs(ls[0] - rs[0]))
                shoulders = (float(min(ls[1], rs[1])), max(width, 0.05))
        for b in boxes:
            if "size" in cfg.rules and (b.x2 - b.x1) * (b.y2 - b.y1) > cfg.max_area:
                self.stats.dropped_size += 1
                continue
            if shoulders is not None and b.center[1] < shoulders[0] - cfg.above_shoulders * shoulders[1]:
                self.stats.dropped_table += 1
                continue
            out.append(b)
        return out

    def _gate(self, dt: float, ref: Box) -> float:
        """How far (normalised) the object may have moved in dt from `ref`."""
        diag = math.hypot(ref.x2 - ref.x1, ref.y2 - ref.y1)
        return self.config.max_speed * max(dt, 0.0) + 0.5 * diag

    def _quality(self, track: _Track, hand: np.ndarray | None) -> float:
        cfg = self.config
        if "track" in cfg.rules:
            q = track.presence * track.score  # steadily seen, and well
        else:
            q = track.box.score if track.matched else 0.0  # this detection's score alone
        if hand is not None:
            cx, cy = track.box.center
            if math.hypot(cx - hand[0], cy - hand[1]) <= self.HAND_RADIUS:
                q += cfg.hand_prior
        return q

    # ------------------------------------------------------------------ update

    def update(self, boxes: list[Box], t: float, pose_nodes: np.ndarray | None = None) -> Box | None:
        """The object node's box for a detection at time `t` (s) that returned `boxes`."""
        cfg, a = self.config, self.ALPHA
        self.stats.detections += 1
        top = max(boxes, key=lambda b: b.score) if boxes else None
        boxes = self.plausible(boxes, pose_nodes)
        # a track from the future (a restarted clock) is gone
        self._tracks = [tr for tr in self._tracks if t >= tr.seen]
        # match boxes to tracks, nearest pairs first, each within how far the object can move
        pairs = sorted(
            (_dist(b, tr.box), i, j)
            for i, tr in enumerate(self._tracks)
            for j, b in enumerate(boxes)
            if _dist(b, tr.box) <= self._gate(t - tr.seen, tr.box)
        )
        used_t: set[int] = set()
        used_b: set[int] = set()
        for tr in self._tracks:
            tr.matched = False
        for _, i, j in pairs:
            if i in used_t or j in used_b:
                continue
            used_t.add(i)
            used_b.add(j)
            tr, b = self._tracks[i], boxes[j]
            tr.box, tr.seen, tr.hits, tr.matched, tr.misses = b, t, tr.hits + 1, True, 0
            tr.presence = (1 - a) * tr.presence + a
            tr.score = (1 - a) * tr.score + a * b.score
        for i, tr in enumerate(self._tracks):
            if i not in used_t:
                tr.presence *= 1 - a
                tr.misses += 1
        self._tracks = [tr for tr in self._tracks if tr.misses < self.MAX_MISSES]
        for j, b in enumerate(boxes):
            if j not in used_b:
                self._tracks.append(_Track(self._next_id, b, t, 1, a, b.score))
                self._next_id += 1
        need = cfg.confirm if "jump" in cfg.rules else 1
        hand = None
        if "hand" in cfg.rules and pose_nodes is not None and np.isfinite(pose_nodes[INDEX]).all():
            hand = pose_nodes[INDEX]
        current = self._by_id(self._chosen)
        # with a node to keep, another place must be confirmed first (a jump); with none (the
        # start, or the old track lost), whatever this detection saw may be the node at once
        ready = [tr for tr in self._tracks if tr.hits >= need or (current is None and tr.matched)]
        best = max(ready, key=lambda tr: self._quality(tr, hand), default=None)
        if best is not None and current is not None and best is not current and current.matched:
            if self._quality(best, hand) < self._quality(current, hand) + self.SWITCH_MARGIN:
                best = current  # not clearly better than the node, which is still seen: keep it
        waiting = [tr.box.score for tr in self._tracks if tr.matched and tr not in ready]
        if waiting and (best is None or max(waiting) > best.box.score):
            self.stats.held += 1  # a better-scoring box elsewhere waits for confirmation
        if best is None:
            self._chosen = None
            return None
        if not best.matched and t - best.seen > cfg.coast_s:
            self._chosen = best.id  # still the track, but its last box is too old to stand in
            return None
        if current is not None and best is not current:
            self.stats.switches += 1
        if not best.matched:
            self.stats.coasted += 1
        elif top is not None and best.box != top:
            self.stats.not_top += 1
        self._chosen = best.id
        return best.box
