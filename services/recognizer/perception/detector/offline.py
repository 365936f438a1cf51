"""Make ultralytics run with no network access: call `prepare_offline()` before importing it.

Two traps (found when the environment was set up): training and validation look up `Arial.ttf` online unless one lies
in ultralytics' settings directory (which is `$YOLO_CONFIG_DIR/Ultralytics`, not the folder itself), and several helpers check for updates or hub access unless
`YOLO_OFFLINE=1`. We point `YOLO_CONFIG_DIR` at a project folder, copy matplotlib's DejaVuSans
there as `Arial.ttf` and as `Arial.Unicode.ttf` (what ultralytics' plotting asks for when a class
name is not ASCII, e.g. "éponge"), and set the offline flag. The test suite proves the result by making any
socket connection raise during a tiny training run.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

log = logging.getLogger(__name__)

DEFAULT_CONFIG_DIR = Path(
    os.environ.get("TELEOP_YOLO_CONFIG_DIR", Path.home() / ".cache" / "teleop" / "ultralytics")
)


#: Fonts ultralytics' `check_font` would download: Arial.ttf, and Arial.Unicode.ttf for labels
#: that are not ASCII. DejaVuSans stands in for both (it covers Latin, Greek and Cyrillic).
FONTS = ("Arial.ttf", "Arial.Unicode.ttf")


def _font_source() -> Path:
    import matplotlib

    font = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    if not font.is_file():
        raise FileNotFoundError(f"no TTF font to stand in for Arial.ttf (looked for {font})")
    return font


def prepare_offline(config_dir: Path | None = None) -> Path:
    """Set the ultralytics environment for offline use; returns the settings directory."""
    if "ultralytics" in __import__("sys").modules and os.environ.get("YOLO_OFFLINE") != "1":
        log.warning(
            "ultralytics was imported before prepare_offline(); its settings may already point online"
        )
    cfg = Path(os.environ.get("YOLO_CONFIG_DIR") or config_dir or DEFAULT_CONFIG_DIR)
    cfg.mkdir(parents=True, exist_ok=True)
    # ultralytics reads its settings (and fonts) from YOLO_CONFIG_DIR/Ultralytics
    user_dir = cfg / "Ultralytics"
    user_dir.mkdir(parents=True, exist_ok=True)
    for name in FONTS:
        font = user_dir / name
        if not font.is_file():
            shutil.copyfile(_font_source(), font)
    os.environ["YOLO_CONFIG_DIR"] = str(cfg)
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ.setdefault("YOLO_VERBOSE", "False")
    return cfg


def disable_ultralytics_sync() -> None:
    """Turn off ultralytics' analytics/hub sync in its settings file (after import)."""
    from ultralytics.utils import SETTINGS

    if SETTINGS.get("sync", False):
        SETTINGS.update({"sync": False})
