"""A damaged checkpoint is refused with an error that names the file and the key."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from services.recognizer.checkpoint import (
    SHIPPED_CHECKPOINT,
    Checkpoint,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from services.recognizer.preprocess import PreprocessConfig
from services.recognizer.streaming import StreamingRecognizer
from shared.layout import FRAME_LAYOUT
from tests.helpers import random_model


def _shipped_blob() -> dict[str, Any]:
    return torch.load(SHIPPED_CHECKPOINT, map_location="cpu", weights_only=True)


@pytest.mark.parametrize(
    "key, value",
    [
        ("layout", "x"),
        ("model", "extra"),  # replaced below by a dict with an unknown setting
        ("preprocess", "extra"),
        ("window_size", "forty"),
        ("window_size", 0),
        ("state_dict", [1, 2]),
        ("classes", 5),
        ("classes", ["cut", "stab", "flip", "wipe", "idle"]),
        ("classes", ["cut", "cut", "flip", "push", "idle"]),
        # raw ValueError / TypeError / RuntimeError, or loaded and died on the 40th frame, before:
        ("window_size", 40.9),
        ("fps", "abc"),
        ("metrics", [1, 2]),
        ("train", 5),
        ("preprocess", {"center_node": 9}),
        ("preprocess", {"scale_node": -20}),
        ("preprocess", {"max_center_missing": 2.0}),
        ("model", {"hidden": -4}),
        # read later by eval / calibrate, which ended in IndexError / TypeError tracebacks
        ("train", {"tempo_augment": [0.6]}),
        ("train", {"seed": None}),
        ("train", {"onset_frames": "six"}),
    ],
)
def test_a_bad_key_is_named_with_the_file(tmp_path: Path, key: str, value: Any) -> None:
    blob = _shipped_blob()
    if value == "extra":
        value = {**blob[key], "surprise": 1}
    elif isinstance(value, dict):
        value = {**blob[key], **value}
    blob[key] = value
    path = tmp_path / "damaged.pt"
    torch.save(blob, path)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    assert "damaged.pt" in str(info.value) and f"'{key}'" in str(info.value)


def test_the_shipped_checkpoint_still_loads() -> None:
    ck = load_checkpoint(SHIPPED_CHECKPOINT)
    assert ck.window_size == 40 and ck.classes[-1] == "idle"


def _position_checkpoint(tmp_path: Path, pooled: int, window: int) -> Path:
    model = random_model(position_window=pooled)
    ck = Checkpoint(model, FRAME_LAYOUT, window, ["cut", "stab", "flip", "push", "idle"], PreprocessConfig())
    return save_checkpoint(tmp_path / "pos.pt", ck)


def test_a_position_pool_checkpoint_round_trips(tmp_path: Path) -> None:
    path = _position_checkpoint(tmp_path, 12, 12)
    ck = load_checkpoint(path)
    assert ck.model.cfg.pool == "position" and ck.model.cfg.window == 12
    torch.testing.assert_close(ck.model.frame_weights(), random_model(position_window=12).frame_weights())
    assert StreamingRecognizer.from_checkpoint(path).window_size == 12


def test_a_position_pool_of_another_length_than_the_window_is_refused(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="window_size.*pools 12 frame positions"):
        load_checkpoint(_position_checkpoint(tmp_path, 12, 40))


@pytest.mark.parametrize("setting", [{"pool": "max"}, {"pool": "position", "window": 40.0}])
def test_a_bad_pool_setting_is_named_with_the_file(tmp_path: Path, setting: dict[str, Any]) -> None:
    blob = _shipped_blob()
    blob["model"] = {**blob["model"], **setting}
    path = tmp_path / "damaged.pt"
    torch.save(blob, path)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    assert "damaged.pt" in str(info.value) and "'model'" in str(info.value)


def test_a_preprocess_that_does_not_feed_the_model_is_refused(tmp_path: Path) -> None:
    """Without velocities the preprocess makes fewer features a node than the model takes. It used
    to load and fail on the first full window, ~2 s into the service."""
    blob = _shipped_blob()
    takes = PreprocessConfig(**blob["preprocess"]).n_features
    blob["preprocess"] = {**blob["preprocess"], "velocity": False}
    makes = PreprocessConfig(**blob["preprocess"]).n_features
    assert makes < takes
    path = tmp_path / "damaged.pt"
    torch.save(blob, path)
    with pytest.raises(
        CheckpointError, match=rf"damaged.pt: key 'preprocess' makes {makes} features .* takes {takes}"
    ):
        load_checkpoint(path)


def test_a_missing_or_corrupt_checkpoint_is_named_before_the_network(tmp_path) -> None:
    """A missing --checkpoint was never mentioned while no router was up (the service only
    logged 'router not reachable'), and a corrupt one said 'not a readable checkpoint
    (174812789)', torch's bare KeyError."""
    from services.recognizer.settings import RecognizerSettings
    from shared.settings import SettingsError

    with pytest.raises((SettingsError, ValueError), match="none.pt is not a file"):
        RecognizerSettings(checkpoint=tmp_path / "none.pt")
    junk = tmp_path / "junk.pt"
    junk.write_text("junk\n")
    assert RecognizerSettings(checkpoint=junk).checkpoint == junk
    with pytest.raises(CheckpointError, match=r"junk.pt: not a readable torch checkpoint .*KeyError"):
        load_checkpoint(junk)
