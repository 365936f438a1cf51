"""False positives on real photographs without a sponge: per image, and per frame of a video of them.

    teleop detector negatives --out runs/detector/negatives      # write the evaluation set
    teleop detector eval --negatives runs/detector/negatives     # score the shipped detector on it

**The evaluation set** is every colour photograph that ships inside the installed scikit-image
wheel (the RGB / RGBA files of `skimage/data`: astronaut, chelsea, coffee, rocket, the Hubble
deep field, the retina, the motorcycle pair, ...) and ultralytics' two (`assets/bus.jpg`,
`assets/zidane.jpg`). None shows a sponge; three show people (astronaut, bus, zidane). The
detector's training never uses them (`person.py` lists what it uses instead).

Each photograph is fitted into a 640x480 camera frame (scaled to fit, grey border). Per image,
the run-time detector (its letterbox, NMS and the `conf` floor) either reports a sponge or not.
Per frame, the photograph plays for `frames` frames with camera noise through a fresh
`Perceiver` (MediaPipe Pose, the detector on its stride, the box selection and the confidence
floor of the settings), as `teleop extract` over a clip of it would, and the share of frames
with an object node (what reaches the recognizer) is counted. Images where MediaPipe finds a person are reported apart: the operator is always in view.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from services.recognizer.perception.settings import PerceptionSettings
from shared.image_files import image_files

log = logging.getLogger(__name__)

FRAME_SIZE = (640, 480)
#: ultralytics' bundled photographs (both show people)
ULTRALYTICS_ASSETS = ("bus.jpg", "zidane.jpg")
#: the set as installed here (scikit-image 0.26, ultralytics 8.4): 16 photographs, by file stem
EVALUATION_STEMS = (
    "astronaut", "chelsea", "chessboard_RGB", "coffee", "color", "horse", "hubble_deep_field", "ihc",
    "logo", "motorcycle_left", "motorcycle_right", "phantom", "retina", "rocket", "bus", "zidane",
)  # fmt: skip
#: the photographs of the set that show people (by file stem); elsewhere MediaPipe decides
WITH_PEOPLE = frozenset({"astronaut", "bus", "zidane"})


def fit_frame(image: np.ndarray, size: tuple[int, int] = FRAME_SIZE) -> np.ndarray:
    """`image` scaled to fit a width x height frame, centred on grey (114, the detector's pad)."""
    w, h = size
    ih, iw = image.shape[:2]
    r = min(w / iw, h / ih)
    nw, nh = max(1, round(iw * r)), max(1, round(ih * r))
    out = np.full((h, w, 3), 114, np.uint8)
    y, x = (h - nh) // 2, (w - nw) // 2
    out[y : y + nh, x : x + nw] = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
    return out


def evaluation_photos() -> list[tuple[str, np.ndarray]]:
    """(stem, BGR image) of the evaluation set, as installed; sorted by name (read once)."""
    return list(_evaluation_photos())


@functools.lru_cache(maxsize=1)
def _evaluation_photos() -> tuple[tuple[str, np.ndarray], ...]:
    import importlib.util

    from PIL import Image

    out: list[tuple[str, np.ndarray]] = []
    sk = importlib.util.find_spec("skimage")
    ul = importlib.util.find_spec("ultralytics")
    if sk is None or sk.origin is None or ul is None or ul.origin is None:
        raise FileNotFoundError(
            "scikit-image and ultralytics must be installed: the set is their photographs"
        )
    files = sorted((Path(sk.origin).parent / "data").iterdir())
    files += [Path(ul.origin).parent / "assets" / name for name in ULTRALYTICS_ASSETS]
    for path in files:
        if path.suffix.lower() not in (".png", ".jpg", ".jpeg"):
            continue
        try:
            with Image.open(path) as im:
                if im.mode not in ("RGB", "RGBA"):
                    continue  # grey, binary or palette: not a colour photograph
                rgb = np.asarray(im.convert("RGB"))
        except OSError:
            continue
        if min(rgb.shape[:2]) < 64:
            continue
        image = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        image.flags.writeable = False  # shared by every caller
        out.append((path.stem, image))
    return tuple(out)


def write_evaluation_set(out: Path) -> list[Path]:
    """Write the set, fitted to 640x480, as OUT/<stem>.png; returns the files."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for stem, image in evaluation_photos():
        path = out / f"{stem}.png"
        if not cv2.imwrite(str(path), fit_frame(image)):
            raise OSError(f"could not write {path}")
        written.append(path)
    return written


def load_folder(folder: Path) -> list[tuple[str, np.ndarray]]:
    """(stem, BGR frame) of every readable image in a folder, fitted to 640x480."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"--negatives {folder}: not a folder")
    files = image_files(folder)
    out = []
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if img is None:
            log.warning("%s: unreadable image, skipped", f)
            continue
        out.append((f.stem, fit_frame(img)))
    if not out:
        raise ValueError(f"--negatives {folder}: no readable images in it")
    return out


@dataclass
class ImageResult:
    name: str
    person: bool  # shows people: known for the evaluation set, MediaPipe's finding for others
    detector_boxes: int  # boxes scoring conf or more (detector alone)
    detector_top: float  # their best score (0: none)
    frames: int
    frames_with_node: int  # of the Perceiver's frames (pose + detector + selection)


@dataclass
class NegativesResult:
    images: int
    with_people: int
    images_with_sponge: int  # the detector alone reports one (box >= conf)
    people_images_with_sponge: int
    frames: int
    frames_with_node: int
    box_select: str
    conf: float
    per_image: list[ImageResult] = field(default_factory=list)

    @property
    def image_rate(self) -> float:
        return self.images_with_sponge / max(self.images, 1)

    @property
    def frame_rate(self) -> float:
        return self.frames_with_node / max(self.frames, 1)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["image_false_positive_rate"] = round(self.image_rate, 4)
        d["frame_false_positive_rate"] = round(self.frame_rate, 4)
        return d

    def summary(self) -> str:
        found = [r.name for r in self.per_image if r.detector_boxes]
        return (
            f"{self.images_with_sponge} of {self.images} images report a sponge ({self.image_rate:.1%}; "
            f"{self.people_images_with_sponge} of the {self.with_people} with people)"
            f"{': ' + ', '.join(found) if found else ''}; object node in {self.frames_with_node} of "
            f"{self.frames} frames ({self.frame_rate:.1%}, box selection {self.box_select}, conf {self.conf})"
        )


def evaluate_negatives(
    images: list[tuple[str, np.ndarray]],
    settings: PerceptionSettings,
    frames: int = 20,
    noise: float = 2.0,
    seed: int = 0,
    progress: bool = False,
) -> NegativesResult:
    """Score the detector of `settings` on sponge-free frames (see the module docstring)."""
    from tqdm import tqdm

    from services.recognizer.perception.detector.backends import make_detector
    from services.recognizer.perception.perceiver import Perceiver

    rng = np.random.default_rng(seed)
    per_image = []
    detector = make_detector(
        settings.backend,
        settings.weights,
        settings.conf,
        settings.imgsz,
        settings.threads,
        settings.color_low,
        settings.color_high,
        settings.color_min_area,
    )
    for name, frame in tqdm(images, desc="negatives", unit="img", disable=not progress):
        boxes = [
            b for b in detector.detect(frame) if b.cls == settings.target_class and b.score >= settings.conf
        ]
        # each photograph is its own clip: a fresh MediaPipe tracker and box selector (carried
        # over from the previous photograph, the tracked pose decided by luck which boxes the
        # table rule dropped)
        with_node = 0
        found_person = False
        with Perceiver(settings, detector=detector) as perceiver:
            for k in range(frames):
                noisy = np.clip(frame + rng.normal(0, noise, frame.shape), 0, 255).astype(np.uint8)
                result = perceiver.process(noisy, k, k / 30)
                with_node += bool(np.isfinite(result.nodes[7]).all())  # what reaches the graph
                found_person |= result.person
        # the evaluation set's people are known (MediaPipe also "finds" one on a motorcycle)
        person = name in WITH_PEOPLE if name in EVALUATION_STEMS else found_person
        per_image.append(
            ImageResult(
                name, person, len(boxes), max((b.score for b in boxes), default=0.0), frames, with_node
            )
        )
    return NegativesResult(
        images=len(per_image),
        with_people=sum(r.person for r in per_image),
        images_with_sponge=sum(r.detector_boxes > 0 for r in per_image),
        people_images_with_sponge=sum(r.detector_boxes > 0 and r.person for r in per_image),
        frames=sum(r.frames for r in per_image),
        frames_with_node=sum(r.frames_with_node for r in per_image),
        box_select=settings.box_select,
        conf=settings.conf,
        per_image=per_image,
    )
