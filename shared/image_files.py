"""Folders of images as frame sequences: which files count as images, and the order they play in.

Used by `teleop extract` (recognizer side) and the operator's image-folder source, so a folder
gives the same frames in the same order to both. The order is natural (digit-aware): cameras and
exporters often write `frame_9.png` before `frame_10.png` without zero padding, and a text sort
would put frame 10 between 1 and 2.
"""

from __future__ import annotations

import re
from pathlib import Path

#: Suffixes (lower case) read as images; OpenCV reads all of them.
IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")

_DIGITS = re.compile(r"(\d+)")


def natural_key(path: Path | str) -> tuple[tuple[str | int, ...], str]:
    """Sort key of a file name: runs of digits compare as numbers, the rest case-insensitively.

    `re.split` with a capturing group alternates text and digits (text first, maybe empty), so
    two keys always compare str with str and int with int; the name itself breaks ties
    (`frame_7` and `frame_007`) so the order is total.
    """
    name = Path(path).name
    parts = _DIGITS.split(name)
    return tuple(int(p) if i % 2 else p.casefold() for i, p in enumerate(parts)), name


def is_image(path: Path) -> bool:
    return path.suffix.lower() in IMAGE_SUFFIXES


def image_files(folder: Path | str) -> list[Path]:
    """The image files directly in `folder`, in natural order."""
    return sorted((p for p in Path(folder).iterdir() if p.is_file() and is_image(p)), key=natural_key)
