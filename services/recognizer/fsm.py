"""The finite-state machine between the classifier and the robot (paper, Sec. II.C).

The paper's rule: the robot executes an action only once the same action has been recognised
K times in a row; while executing, it switches only when a new action is recognised K times in
a row; inconsistent predictions are ignored (the current action continues, or the robot stays
idle). Beyond the paper, so the robot never moves when nobody asks it to:

- a confidence floor: a prediction below it counts as "no confident action" (unless it is the
  action already being executed, which it only confirms);
- while executing, a run of idle and no-confident-action frames leads to hold once it is
  `hold_k` long (K unless set; the service uses 10) and at least half of it is idle, once it
  ends in `hold_k` idle frames in a row, or once it is `uncertain_hold` long (1 s at 20 fps)
  with hardly any idle in it: an operator who stops is seen as idle within `hold_k` frames, whereas a
  model unsure between two actions mid-action (it happens when an action's rhythm changes) is
  the paper's "inconsistent predictions are ignored", bounded so it cannot run on for ever;
- no classifiable window (operator out of view, observations stopped) for longer than
  `lost_timeout_s` leads to hold.

The machine is pure: it is fed (label, confidence, time) and returns a `Decision`; every
transition is logged with its reason. Times are the caller's monotonic clock (the service's
`time.monotonic()`), so a wall-clock step cannot stretch or cut the lost-observation timeout.
The service turns decisions into ActionCommands.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from shared.schemas import ACTION_CLASSES, IDLE

log = logging.getLogger(__name__)

UNCERTAIN = "uncertain"
HOLD = "hold"
MAX_LOST_TIMEOUT_S = 10.0  # longest hold-on-lost-operator delay a setting may ask for


@dataclass(frozen=True)
class FSMConfig:
    k: int = 5
    confidence_floor: float = 0.85  # RecognizerSettings.confidence_floor, the service default
    lost_timeout_s: float = 1.0
    uncertain_hold: int = 20
    # idle frames that stop a running action (None: k). Longer rides out an operator's brief pause
    # mid-action (which a model may read as idle) at the price of a later stop.
    hold_k: int | None = None

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ValueError(f"FSM k must be >= 1, got {self.k}")
        if self.hold_k is not None and not 1 <= self.hold_k <= self.uncertain_hold:
            raise ValueError(
                f"FSM hold_k must be in [1, uncertain_hold ({self.uncertain_hold})], got {self.hold_k}"
            )
        if self.uncertain_hold < self.k:
            raise ValueError(f"FSM uncertain_hold must be >= k ({self.k}), got {self.uncertain_hold}")
        if not 0.0 <= self.confidence_floor <= 1.0:
            raise ValueError(f"confidence floor must be in [0, 1], got {self.confidence_floor}")
        if not 0.0 < self.lost_timeout_s <= MAX_LOST_TIMEOUT_S:  # inf would never hold on a lost operator
            raise ValueError(
                f"lost_timeout_s must be in (0, {MAX_LOST_TIMEOUT_S}], got {self.lost_timeout_s}"
            )


@dataclass(frozen=True)
class Transition:
    time: float
    before: str
    after: str
    reason: str


@dataclass
class Decision:
    """What the robot should do after this step, and the machine's state for display."""

    desired: str  # an action name or "hold"
    state: str  # idle | confirming | executing | hold
    candidate: str | None
    count: int
    needed: int
    reason: str
    transition: Transition | None = None


@dataclass
class ActionFSM:
    config: FSMConfig = field(default_factory=FSMConfig)
    current: str | None = None  # action being executed, None = idle/hold
    candidate: str | None = None
    count: int = 0
    idle_votes: int = 0  # idle frames in the current hold-candidate run (the rest were uncertain)
    idle_streak: int = 0  # idle frames in a row at the end of that run
    held: bool = False  # True once we went to hold (vs. never having acted)
    last_valid_time: float | None = None
    reason: str = "start"
    transitions: list[Transition] = field(default_factory=list)

    def _normalise(self, label: str | None, confidence: float, familiar: bool = True) -> str | None:
        if label is None:
            return None
        if label != IDLE and label not in ACTION_CLASSES:
            raise ValueError(f"unknown label {label!r}")
        # The floor and the unfamiliar-motion gate guard starting and switching; a weak vote for
        # the action already running still agrees with it (otherwise a dip in confidence would
        # stop and restart the robot).
        weak = confidence < self.config.confidence_floor or not familiar
        if label in ACTION_CLASSES and weak and label != self.current:
            return UNCERTAIN
        return label

    def _switch(self, now: float, new: str | None, reason: str) -> Transition:
        before = self.current or (HOLD if self.held else IDLE)
        self.current = new
        if new is None:
            self.held = True
        after = new or HOLD
        t = Transition(now, before, after, reason)
        self.transitions.append(t)
        self.reason = reason
        log.info("FSM %s -> %s: %s", before, after, reason)
        return t

    def step(self, label: str | None, confidence: float, now: float, familiar: bool = True) -> Decision:
        """Feed one recognition (None = no classifiable window this frame); `familiar=False` is the
        gate's "unsure": the window may not count toward starting or switching an action."""
        k = self.config.k
        hk = k if self.config.hold_k is None else self.config.hold_k
        transition: Transition | None = None
        if label is not None and not math.isfinite(confidence):
            label = None  # a NaN probability is no recognition (and NaN < floor would be False)
        if (
            label is not None
            and self.last_valid_time is not None
            and now - self.last_valid_time > self.config.lost_timeout_s
        ):
            # A gap in the stream: hold as `tick` would have (a caller that only steps, or a
            # ticker a little late, must not keep executing), and "K in a row" starts over. Before
            # the floor is applied: a weak vote for the action from before the gap is no vote.
            transition = self.tick(now)  # (which also resets the count)
        lab = self._normalise(label, confidence, familiar)
        if lab is None:
            transition = self.tick(now)
        else:
            self.last_valid_time = now
            # idle and "no confident action" both argue for hold: they count as one candidate
            group = IDLE if lab in (IDLE, UNCERTAIN) else lab
            target = group if group != IDLE else None
            if target == self.current:
                self.candidate, self.count = None, 0
            else:
                if group == self.candidate:
                    self.count += 1
                else:
                    self.candidate, self.count, self.idle_votes, self.idle_streak = group, 1, 0, 0
                self.idle_votes += lab == IDLE
                self.idle_streak = self.idle_streak + 1 if lab == IDLE else 0
                if target is not None and self.count >= k:
                    transition = self._switch(now, target, f"{target} recognised {k} times in a row")
                    self.candidate, self.count = None, 0
                elif target is None and self.idle_streak >= hk and self.idle_streak < self.count:
                    # K idle in a row hold whatever uncertainty came before them in the run
                    transition = self._switch(
                        now,
                        None,
                        f"idle recognised {hk} times in a row (after {self.count - self.idle_votes} uncertain)",
                    )
                    self.candidate, self.count = None, 0
                elif target is None and self.count >= hk and 2 * self.idle_votes >= self.count:
                    if self.idle_votes == self.count:
                        why = f"idle recognised {self.count} times in a row"
                    else:
                        why = f"idle or no confident action {self.count} times in a row ({self.idle_votes} idle)"
                    transition = self._switch(now, None, why)
                    self.candidate, self.count = None, 0
                elif target is None and self.count >= self.config.uncertain_hold:
                    transition = self._switch(
                        now, None, f"no confident action recognised {self.count} times in a row"
                    )
                    self.candidate, self.count = None, 0
        return self.decision(transition)

    def tick(self, now: float) -> Transition | None:
        """Advance time without a recognition; holds when nothing valid came for too long."""
        if self.last_valid_time is None:
            return None
        gap = now - self.last_valid_time
        if gap <= self.config.lost_timeout_s:
            return None
        self.candidate, self.count = None, 0  # a run of recognitions does not span the gap
        if self.current is None:
            return None
        return self._switch(now, None, f"no classifiable observation for {gap:.1f} s (operator out of view?)")

    def decision(self, transition: Transition | None = None) -> Decision:
        if self.candidate is not None:
            state = "confirming"
        elif self.current is not None:
            state = "executing"
        else:
            state = HOLD if self.held else IDLE
        needed = self.config.k
        if self.candidate == IDLE and self.config.hold_k is not None:
            needed = self.config.hold_k
        if self.candidate == IDLE and 2 * self.idle_votes < self.count:
            # a run of mostly uncertain frames holds only at uncertain_hold (or K idle in a
            # row): "confirming idle (12/5)" read as overdue while the robot kept executing
            needed = self.config.uncertain_hold
        return Decision(
            desired=self.current or HOLD,
            state=state,
            candidate=self.candidate,
            count=self.count,
            needed=needed,
            reason=self.reason,
            transition=transition,
        )
