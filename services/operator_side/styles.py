"""The ways of doing each action, and the motions that are none of them: one vocabulary for both
synthetic operators.

An action's definition (docs/actions.md) fixes what the camera must see -- a cut saws just above
the object, a push moves the object with the hand -- and leaves the rest free: which side the
hand comes from, the stroke's direction and length, how the hand is held, pauses. A model trained
on one way of doing an action learns that way, not the action, so both generators draw a *style*
per action segment from the families below and write it into the session's `meta`. The
generalisation benchmark holds each family out in turn (trained on all the others).

Non-actions are motions an operator makes between actions that must never move the robot
(gestures, reaching elsewhere, touching the face, drinking, ...): frames labelled -1 like idle.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from shared.schemas import ACTION_CLASSES

#: Style families per action. Every generator implements every style listed here.
STYLES: Mapping[str, tuple[str, ...]] = {
    # stroke along the body's left-right axis / toward and away from the body / at a slant
    "cut": ("across", "depth", "diagonal"),
    # vertical plunges / along a slanted line / two quick plunges then a rest
    "stab": ("straight", "angled", "double"),
    # approach from the outer side / from the near (body) side / a partial turn lifted high
    "flip": ("side", "front", "partial"),
    # one-way strokes left or right, the hand coming back over the object / strokes away from and
    # toward the body / back-and-forth without letting go / the side of the hand leading
    "push": ("sideways", "depth", "back_forth", "edge"),
}

#: Motions that are none of the four actions (labelled -1).
NON_ACTIONS: tuple[str, ...] = ("wave", "reach", "face", "drink", "straighten", "talk")

#: The generators `teleop synth --generator` offers.
GENERATORS: tuple[str, ...] = ("planar", "3d")


def all_styles() -> list[str]:
    """Every style as 'action:style' (what --styles and the benchmark name)."""
    return [f"{a}:{s}" for a in ACTION_CLASSES for s in STYLES[a]]


def parse_styles(text: str | Iterable[str] | None) -> dict[str, tuple[str, ...]]:
    """'push:edge,cut:depth' -> {action: allowed styles}; actions not named keep all their styles.

    Raises ValueError naming the unknown entry and the valid ones.
    """
    if text is None:
        return dict(STYLES)
    items = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    chosen: dict[str, list[str]] = {}
    for item in items:
        action, _, style = item.partition(":")
        if action not in STYLES or style not in STYLES[action]:
            raise ValueError(f"unknown style {item!r}; valid styles: {', '.join(all_styles())}")
        chosen.setdefault(action, []).append(style)
    return {a: tuple(chosen.get(a, STYLES[a])) for a in ACTION_CLASSES}


def excluding(style: str) -> dict[str, tuple[str, ...]]:
    """Every style but `style` ('action:style'): the training side of a leave-one-style-out fold."""
    action, _, name = style.partition(":")
    if action not in STYLES or name not in STYLES[action]:
        raise ValueError(f"unknown style {style!r}; valid styles: {', '.join(all_styles())}")
    return {a: tuple(s for s in STYLES[a] if not (a == action and s == name)) for a in ACTION_CLASSES}


def check_generator(name: str) -> str:
    if name not in GENERATORS:
        raise ValueError(f"unknown generator {name!r}; valid generators: {', '.join(GENERATORS)}")
    return name
