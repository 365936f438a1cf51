"""A damaged checkpoint is refused with an error that names the file and the key."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from services.recognizer.checkpoint import SHIPPED_CHECKPOINT, CheckpointError, load_checkpoint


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
    ],
)
def test_a_bad_key_is_named_with_the_file(tmp_path: Path, key: str, value: Any) -> None:
    blob = _shipped_blob()
    if value == "extra":
        value = {**blob[key], "surprise": 1}
    blob[key] = value
    path = tmp_path / "damaged.pt"
    torch.save(blob, path)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    assert "damaged.pt" in str(info.value) and f"'{key}'" in str(info.value)


def test_the_shipped_checkpoint_still_loads() -> None:
    ck = load_checkpoint(SHIPPED_CHECKPOINT)
    assert ck.window_size == 40 and ck.classes[-1] == "idle"
