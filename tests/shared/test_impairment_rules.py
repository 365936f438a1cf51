"""Impairment parameters beyond latency and loss: reorder, the seed, globs, no-op rules."""

from __future__ import annotations

import pytest

from shared.impairment import ImpairedSender, ImpairmentSpecError, parse_spec, rule_for, stream_seed


def test_reorder_holds_back_the_given_fraction_by_at_least_20_ms() -> None:
    imp = rule_for(parse_spec("robot/command=reorder:0.1"), "robot/command")
    assert imp is not None  # a reorder-only rule is no no-op
    s = ImpairedSender(lambda p: None, imp, seed=1)
    d = [s._delay() for _ in range(20_000)]
    held = [x for x in d if x > 0]
    assert s.reordered == len(held) and abs(len(held) / len(d) - 0.1) < 0.01
    assert min(held) >= 0.02


def test_the_impair_seed_changes_the_draws() -> None:
    assert stream_seed(0, "robot/command") != stream_seed(1, "robot/command")


def test_a_star_is_one_chunk() -> None:
    rules = parse_spec("robot/*=loss:0.5", known_streams=None)
    assert rule_for(rules, "robot/a/b") is None
    with pytest.raises(ImpairmentSpecError, match="matches no stream"):
        parse_spec("*=loss:0.5")


def test_a_first_rule_without_impairment_exempts_its_stream() -> None:
    rules = parse_spec("robot/command=loss:0;**=loss:0.5")
    assert rule_for(rules, "robot/command") is None and rule_for(rules, "robot/state") is not None


def test_a_probability_of_zero_is_accepted() -> None:
    assert parse_spec("robot/command=loss:0,dup:0")
