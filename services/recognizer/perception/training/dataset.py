"""Write a synthetic sponge-detection dataset in YOLO format, split train/val/test like the paper.

    teleop detector synth --out runs/detector/synth --count 400 --seed 0

Layout (what ultralytics and Roboflow exports use):
    OUT/data.yaml                       path, train/val/test folders, names {0: sponge}
    OUT/images/{train,val,test}/NNNNN.jpg
    OUT/labels/{train,val,test}/NNNNN.txt   "0 cx cy w h" normalised, empty file = no sponge
    OUT/manifest.json                   seed, counts and generator settings, to reproduce it

Each image is drawn from its own seed (seed * 1_000_003 + index), so image k is the same
whatever the count and the split, and a dataset can be regenerated exactly.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from services.recognizer.perception.training.scene import RECIPES, make_scene
from shared.files import atomic_write_text

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
CLASS_NAME = "sponge"


@dataclass(frozen=True)
class SplitCounts:
    train: int
    val: int
    test: int


def split_counts(count: int, fractions: tuple[float, float, float] = (0.7, 0.2, 0.1)) -> SplitCounts:
    if count < 3:
        raise ValueError(f"a dataset needs at least 3 images (one per split), got {count}")
    if abs(sum(fractions) - 1.0) > 1e-6 or min(fractions) <= 0:
        raise ValueError(f"split fractions must be positive and sum to 1, got {fractions}")
    val = max(1, round(count * fractions[1]))
    test = max(1, round(count * fractions[2]))
    return SplitCounts(count - val - test, val, test)


def write_data_yaml(root: Path) -> Path:
    path = root / "data.yaml"
    atomic_write_text(
        path,
        f"# synthetic sponge dataset (teleop detector synth); see manifest.json\n"
        # quoted (JSON is YAML): a folder name with " #" or ": " was cut short or did not parse
        f"path: {json.dumps(str(root.resolve()))}\ntrain: images/train\nval: images/val\ntest: images/test\n"
        f"names:\n  0: {CLASS_NAME}\n",
    )
    return path


def yolo_label(box: tuple[int, int, int, int] | None, width: int, height: int) -> str:
    if box is None:
        return ""
    x1, y1, x2, y2 = box
    cx, cy = (x1 + x2) / 2 / width, (y1 + y2) / 2 / height
    bw, bh = (x2 - x1) / width, (y2 - y1) / height
    return f"0 {cx:.6f} {cy:.6f} {bw:.6f} {bh:.6f}\n"


def split_plan(count: int, seed: int) -> list[str]:
    """The split of every image index: seeded, like Roboflow's random split."""
    counts = split_counts(count)
    plan = ["train"] * counts.train + ["val"] * counts.val + ["test"] * counts.test
    np.random.default_rng(seed).shuffle(plan)
    return plan


def render(
    index: int,
    seed: int,
    width: int = 640,
    height: int = 480,
    jpeg_quality: tuple[int, int] = (60, 95),
    recipe: str = "v2",
) -> tuple[bytes, tuple[int, int, int, int] | None]:
    """Image `index` of the dataset made with `seed` and `recipe` (scene.RECIPES): its JPEG bytes
    and sponge box (None = no sponge)."""
    rng = np.random.default_rng(seed * 1_000_003 + index)
    scene = make_scene(rng, width, height, recipe=recipe)
    quality = int(rng.integers(jpeg_quality[0], jpeg_quality[1] + 1))
    ok, buf = cv2.imencode(".jpg", scene.image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError(f"could not encode image {index}")
    return buf.tobytes(), scene.box


def synthesize(
    out: Path,
    count: int,
    seed: int = 0,
    width: int = 640,
    height: int = 480,
    jpeg_quality: tuple[int, int] = (60, 95),
    progress: bool = True,
    recipe: str = "v2",
) -> Path:
    """Generate the dataset under `out` and return the path of its data.yaml."""
    if recipe not in RECIPES:
        raise ValueError(f"unknown scene recipe {recipe!r}: one of {', '.join(RECIPES)}")
    from tqdm import tqdm

    out = Path(out)
    for sub in ("images", "labels"):
        # another run's images left in place would sit in other splits than this run's plan
        # puts them (image k is the same for any count, its split is not): train/val/test leaks
        if (out / sub).is_dir() and any((out / sub).rglob("*.*")):
            raise FileExistsError(
                f"{out / sub} already holds a dataset: write to a new --out, or delete it first"
            )
    counts = split_counts(count)
    plan = split_plan(count, seed)
    for split in SPLITS:
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
    empty = 0
    for index, split in enumerate(tqdm(plan, desc="synth", unit="img", disable=not progress)):
        jpeg, box = render(index, seed, width, height, jpeg_quality, recipe)
        stem = f"{index:05d}"
        (out / "images" / split / f"{stem}.jpg").write_bytes(jpeg)
        (out / "labels" / split / f"{stem}.txt").write_text(yolo_label(box, width, height))
        empty += box is None
    manifest = {
        "generator": "services.recognizer.perception.training.scene.make_scene",
        "recipe": recipe,
        "seed": seed,
        "count": count,
        "splits": {"train": counts.train, "val": counts.val, "test": counts.test},
        "size": [width, height],
        "jpeg_quality": list(jpeg_quality),
        "images_without_sponge": empty,
    }
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=2) + "\n")
    path = write_data_yaml(out)
    log.info(
        "wrote %d images (%d train, %d val, %d test; %d without a sponge) to %s",
        count,
        counts.train,
        counts.val,
        counts.test,
        empty,
        out,
    )
    return path
