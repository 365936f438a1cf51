"""Train YOLO11 Nano from `yolo11n.yaml` with ultralytics, offline, then test and export it.

    teleop detector train --data runs/detector/synth/data.yaml --out runs/detector/train
    teleop detector train --data my_sponges.yaml          # a Roboflow "YOLOv11" export works too

The defaults are the paper's (Section III.B): 100 epochs, lr0 0.001, batch 16, AdamW. There are
no COCO weights to start from here, so the model is trained from scratch. It trains at the input
size the recognizer runs at (`imgsz`, 320 by default: a 640x480 frame becomes 320x240), reports
mAP50 and mAP50-95 on the val and test splits with ultralytics' own validator, exports a static
ONNX model for onnxruntime (the fast run-time path) and writes everything to OUT/metrics.json.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import logging
import re
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from services.recognizer.perception.detector.offline import disable_ultralytics_sync, prepare_offline
from shared.files import atomic_write_text, atomic_write_with

log = logging.getLogger(__name__)


class DetectorJobError(ValueError):
    """A training or install request that cannot be carried out; the message says what to do."""


@dataclass
class TrainConfig:
    data: Path
    out: Path = Path("runs/detector/train")
    model: str = "yolo11n.yaml"  # or a .pt on disk (e.g. COCO yolo11n.pt) to fine-tune
    epochs: int = 100
    lr0: float = 0.001
    batch: int = 16
    optimizer: str = "AdamW"
    imgsz: int = 320
    seed: int = 0
    workers: int = 2
    patience: int = 100
    time_hours: float | None = None  # ultralytics' `time`: a wall-clock budget that overrides epochs
    # ultralytics warms the bias LR up from 0.1 over these epochs: right from scratch, but it
    # knocks a trained model back (a fine-tune of the committed one fell 0.52 -> 0.45 in 4 epochs)
    warmup_epochs: float = 3.0
    cache: bool = True
    export_onnx: bool = True
    # (h, w) of the exported ONNX input; None = the run-time letterbox of the dataset's frame size
    # at `imgsz` (640x480 at 320 -> 256x320). A fixed 256x320 ignored --imgsz.
    onnx_shape: tuple[int, int] | None = None
    plots: bool = False


@dataclass
class TrainResult:
    weights: Path
    onnx: Path | None
    metrics: dict[str, Any] = field(default_factory=dict)


def _split_present(data_yaml: Path, split: str) -> bool:
    import yaml

    cfg = yaml.safe_load(Path(data_yaml).read_text()) or {}
    return bool(cfg.get(split))


def validate_split(weights: Path, data: Path, split: str, imgsz: int, batch: int = 16) -> dict[str, float]:
    """ultralytics' validator on one split of `data`: precision, recall, mAP50, mAP50-95."""
    from ultralytics import YOLO

    metrics = YOLO(str(weights)).val(
        data=str(data),
        split=split,
        imgsz=imgsz,
        batch=batch,
        device="cpu",
        plots=False,
        verbose=False,
        workers=0,
        half=False,
    )
    box = metrics.box
    return {
        "precision": float(box.mp),
        "recall": float(box.mr),
        "map50": float(box.map50),
        "map50_95": float(box.map),
    }


def export_onnx(weights: Path, shape: tuple[int, int]) -> Path:
    """Static-shape ONNX export (no onnxslim: it is not installed and would be fetched)."""
    from ultralytics import YOLO

    path = YOLO(str(weights)).export(
        format="onnx", imgsz=list(shape), dynamic=False, simplify=False, half=False, device="cpu"
    )
    return Path(path)


def export_shape(data: Path, imgsz: int) -> tuple[int, int]:
    """The ONNX input (h, w) for frames of the dataset's size (its manifest's, else 640x480)."""
    from services.recognizer.perception.detector.backends import run_shape

    width, height = 640, 480
    manifest = Path(data).parent / "manifest.json"
    if manifest.is_file():
        with contextlib.suppress(ValueError, TypeError, KeyError):
            width, height = (int(v) for v in json.loads(manifest.read_text())["size"])
    return run_shape(width, height, imgsz)


def _shipped_model_yamls() -> set[str]:
    """Names of the model yamls inside the installed ultralytics package (found without importing it)."""
    spec = importlib.util.find_spec("ultralytics")
    if spec is None or not spec.submodule_search_locations:
        return set()
    models = Path(next(iter(spec.submodule_search_locations))) / "cfg" / "models"
    return {p.name for p in models.rglob("*.yaml")}


def check_model(model: str) -> None:
    """Refuse a `--model` that ultralytics would fetch from the network.

    Accepted: an existing .pt / .yaml file, or a model yaml ultralytics ships (`yolo11n.yaml`:
    ultralytics reads the scale letter off the name and loads its `yolo11.yaml`, as here).
    Anything else, e.g. a bare `yolo11n`, makes `YOLO()` try a download from github.
    """
    path = Path(model)
    if path.is_file():
        if path.suffix.lower() not in (".pt", ".yaml", ".yml", ".onnx"):
            raise DetectorJobError(
                f"--model {model}: expected a .pt checkpoint, a model .yaml or a detector .onnx to continue"
            )
        return
    if path.suffix.lower() == ".pt":
        raise FileNotFoundError(f"initial weights {model} not found (nothing is downloaded here)")
    if path.suffix.lower() in (".yaml", ".yml") and len(path.parts) == 1:
        unified = re.sub(r"(\d+)([nslmx])(.+)?$", r"\1\3", path.name)  # ultralytics' own rule
        if {path.name, unified} & _shipped_model_yamls():
            return
    raise DetectorJobError(
        f"--model {model}: neither a file nor a model yaml ultralytics ships (e.g. yolo11n.yaml); "
        "nothing is downloaded here, so give a .pt on disk to fine-tune"
    )


def _from_onnx(onnx: Path, data: Path, out: Path, imgsz: int) -> Path:
    """OUT/from_onnx.pt: the ONNX detector as a trainable model, its batch norms measured on
    the first 64 training images (`from_onnx.py`)."""
    import cv2

    from services.recognizer.perception.training.evaluate import split_items
    from services.recognizer.perception.training.from_onnx import FromOnnxError, onnx_to_pt

    images = [cv2.imread(str(img), cv2.IMREAD_COLOR) for img, _ in split_items(data, "train")[:64]]
    try:
        return onnx_to_pt(onnx, out / "from_onnx.pt", [i for i in images if i is not None], imgsz)
    except FromOnnxError as exc:
        raise DetectorJobError(f"--model {onnx}: {exc}") from None


def train(cfg: TrainConfig) -> TrainResult:
    data = Path(cfg.data)
    if not data.is_file():
        raise FileNotFoundError(f"dataset file {data} not found (make one with `teleop detector synth`)")
    check_model(cfg.model)  # before YOLO(): an unknown name is fetched from github
    prepare_offline()
    from ultralytics import YOLO

    disable_ultralytics_sync()
    out = Path(cfg.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    start = cfg.model
    if start.lower().endswith(".onnx"):  # continue from a shipped export: rebuild its .pt first
        start = str(_from_onnx(Path(start), data, out, cfg.imgsz))
    model = YOLO(start)
    log.info(
        "training YOLO11n from %s on %s: %d epochs, lr0 %g, batch %d, %s, imgsz %d",
        cfg.model,
        data,
        cfg.epochs,
        cfg.lr0,
        cfg.batch,
        cfg.optimizer,
        cfg.imgsz,
    )
    started = time.time()
    kwargs: dict[str, Any] = dict(
        data=str(data.resolve()),
        epochs=cfg.epochs,
        lr0=cfg.lr0,
        batch=cfg.batch,
        optimizer=cfg.optimizer,
        imgsz=cfg.imgsz,
        seed=cfg.seed,
        workers=cfg.workers,
        patience=cfg.patience,
        device="cpu",
        amp=False,
        project=str(out),
        name="run",
        exist_ok=True,
        plots=cfg.plots,
        cache="ram" if cfg.cache else False,
        pretrained=start.endswith(".pt"),
        verbose=False,
        deterministic=False,
        warmup_epochs=cfg.warmup_epochs,
    )
    if cfg.time_hours:
        kwargs["time"] = cfg.time_hours
    model.train(**kwargs)
    train_s = time.time() - started
    run_dir = out / "run"
    best = run_dir / "weights" / "best.pt"
    if not best.is_file():
        best = run_dir / "weights" / "last.pt"
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}
    config["data"] = str(data.resolve())  # `install` may run from another folder
    metrics: dict[str, Any] = {
        "config": config,
        "train_seconds": round(train_s, 1),
        "epochs_run": _epochs_run(run_dir),
        "weights": str(best),
    }
    for split in ("val", "test"):
        if _split_present(data, split):
            metrics[split] = validate_split(best, data.resolve(), split, cfg.imgsz)
            log.info(
                "%s: mAP50 %.3f, mAP50-95 %.3f", split, metrics[split]["map50"], metrics[split]["map50_95"]
            )
    onnx = None
    if cfg.export_onnx:
        shape = cfg.onnx_shape or export_shape(data, cfg.imgsz)
        onnx = export_onnx(best, shape).resolve()
        metrics["onnx"] = str(onnx)
        metrics["onnx_shape"] = list(shape)
    # whole or absent: load_result refuses a cut-off one as "not a metrics file" of a finished run
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    log.info("trained in %.0f s; weights %s; metrics in %s", train_s, best, out / "metrics.json")
    return TrainResult(best, onnx, metrics)


def _epochs_run(run_dir: Path) -> int | None:
    results = run_dir / "results.csv"
    if not results.is_file():
        return None
    return max(0, len(results.read_text().strip().splitlines()) - 1)


def _recorded_path(recorded: str, run: Path) -> Path:
    """A path from a metrics.json: absolute as written; a relative one (older files stored the
    `--data` as given) against the current folder, else the first folder above the run that has it."""
    path = Path(recorded)
    if path.is_absolute():
        return path
    for base in (Path.cwd(), *Path(run).resolve().parents):
        if (base / path).exists():
            return (base / path).resolve()
    return path.resolve()


def load_result(out: Path) -> TrainResult:
    """The TrainResult of a finished `teleop detector train --out OUT` (from OUT/metrics.json)."""
    path = Path(out) / "metrics.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: is {out} the --out folder of a finished training?")
    try:
        metrics = json.loads(path.read_text())
        weights, data = metrics["weights"], metrics["config"]["data"]
    except (ValueError, KeyError, TypeError) as exc:
        raise DetectorJobError(f"{path}: not a metrics file of `teleop detector train` ({exc!r})") from None
    metrics["config"]["data"] = str(_recorded_path(data, out))
    onnx = metrics.get("onnx")
    return TrainResult(_recorded_path(weights, out), _recorded_path(onnx, out) if onnx else None, metrics)


def install(result: TrainResult, target_dir: Path, stem: str = "sponge_yolo11n") -> Path:
    """Copy the trained ONNX detector and its metrics into `target_dir`.

    Only an ONNX export is installed: run time loads `<stem>.onnx`, so a `.pt` copied there would
    never run while its metrics replaced the ONNX model's. Everything needed (the model, the
    dataset yaml) is checked, and the run-time evaluation done on the source file, before anything
    is copied, so a failure leaves `target_dir` as it was.

    The metrics file gains the dataset's manifest (seed, counts) and the model's mAP on val and
    test measured through the run-time path (`evaluate.py`), next to ultralytics' own.
    """
    from services.recognizer.perception.detector.backends import make_detector
    from services.recognizer.perception.training.evaluate import dataset_samples, evaluate

    if result.onnx is None:
        raise DetectorJobError(
            f"the run of {result.weights} has no ONNX export, and run time loads only {stem}.onnx: "
            "export it first (train with --export-onnx, the default, or call "
            "detector/train.py's export_onnx on that .pt), then install"
        )
    src = Path(result.onnx)
    metrics = dict(result.metrics)
    data = Path(metrics["config"]["data"])
    for what, need in (("ONNX model", src), ("dataset file", data)):
        if not need.is_file():
            raise FileNotFoundError(f"{what} {need} not found: nothing was installed")
    manifest = data.parent / "manifest.json"
    if manifest.is_file():
        metrics["dataset"] = json.loads(manifest.read_text())
    detector = make_detector("yolo", src, conf=0.001, imgsz=int(metrics["config"]["imgsz"]))
    dst = target_dir / f"{stem}{src.suffix}"
    for split in ("val", "test"):
        if _split_present(data, split):
            try:
                res = evaluate(detector, dataset_samples(data, split), node_conf=0.25)
            except ValueError as exc:  # a split folder or an image missing: nothing copied yet
                raise DetectorJobError(
                    f"cannot evaluate on {data} [{split}]: {exc}; nothing was installed"
                ) from None
            metrics[f"{detector.name.split('-')[-1]}_{split}"] = res.as_dict()
            log.info(
                "%s %s: mAP50-95 %.3f (run-time path), hit rate %.2f",
                dst.name,
                split,
                res.map50_95,
                res.hit_rate,
            )
    target_dir.mkdir(parents=True, exist_ok=True)
    # run time loads dst: an interrupted copy must leave the old model, not a truncated one
    with src.open("rb") as fin:
        atomic_write_with(dst, lambda fh: shutil.copyfileobj(fin, fh))
    atomic_write_text(target_dir / f"{stem}.json", json.dumps(metrics, indent=2) + "\n")
    log.info("installed %s (%.1f MB)", dst, dst.stat().st_size / 1e6)
    return dst
