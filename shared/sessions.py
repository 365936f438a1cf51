"""Reader and writer of the keypoint-session `.npz` file (docs/session_format.md).

One file holds one operator session: the 8 graph nodes per frame (NaN where not detected),
a per-frame label (index into `classes`, -1 where no action is labelled), the class names and
the frame rate; optionally per-node confidence and a JSON `meta` string. The synthetic operator,
perception's recorder, replay, training and evaluation all go through these two functions, so a
malformed file fails in one place, with an error naming the file and the offending key.

    data = load_session("runs/data/train/cut_0001.npz")
    save_session("copy.npz", data)
"""

from __future__ import annotations

import io
import json
import math
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shared.files import atomic_write_with
from shared.schemas import ACTION_CLASSES, N_NODES

REQUIRED_KEYS = ("nodes", "labels", "classes", "fps")


class SessionFileError(ValueError):
    """A keypoint-session file is missing, unreadable, or holds a key of the wrong type or shape."""

    def __init__(self, path: str | Path, key: str | None, problem: str) -> None:
        self.path = str(path)
        self.key = key
        where = f"{self.path}" + (f", key '{key}'" if key else "")
        super().__init__(f"{where}: {problem}")


@dataclass
class SessionData:
    """One session in memory; shapes as in docs/session_format.md."""

    nodes: np.ndarray  # float32 [T, 8, 2], NaN = not detected
    labels: np.ndarray  # int16 [T], -1 = no action
    classes: list[str] = field(default_factory=lambda: list(ACTION_CLASSES))
    fps: float = 20.0
    confidence: np.ndarray | None = None  # float32 [T, 8]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.nodes = np.asarray(self.nodes, dtype=np.float32)
        self.labels = np.asarray(self.labels, dtype=np.int16)
        if self.confidence is not None:
            self.confidence = np.asarray(self.confidence, dtype=np.float32)
        _check_arrays("<memory>", self.nodes, self.labels, self.classes, self.fps, self.confidence)

    @property
    def n_frames(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps


def _check_arrays(
    path: str | Path,
    nodes: np.ndarray,
    labels: np.ndarray,
    classes: list[str],
    fps: float,
    confidence: np.ndarray | None,
) -> None:
    if nodes.ndim != 3 or nodes.shape[1:] != (N_NODES, 2):
        raise SessionFileError(path, "nodes", f"shape {nodes.shape}, expected [T, {N_NODES}, 2]")
    if np.isinf(nodes).any():
        raise SessionFileError(path, "nodes", "holds infinity (use NaN for 'not detected')")
    t = nodes.shape[0]
    if labels.shape != (t,):
        raise SessionFileError(
            path, "labels", f"shape {labels.shape}, expected [{t}] (one per frame of nodes)"
        )
    if len(classes) == 0 or not all(isinstance(c, str) and c for c in classes):
        raise SessionFileError(path, "classes", f"must be non-empty class names, got {classes!r}")
    if labels.size and (labels.min() < -1 or labels.max() >= len(classes)):
        raise SessionFileError(
            path, "labels", f"values in [{labels.min()}, {labels.max()}], allowed -1..{len(classes) - 1}"
        )
    if not np.isfinite(fps) or fps <= 0:
        raise SessionFileError(path, "fps", f"must be a positive number, got {fps!r}")
    if confidence is not None and confidence.shape != (t, N_NODES):
        raise SessionFileError(path, "confidence", f"shape {confidence.shape}, expected [{t}, {N_NODES}]")
    if confidence is not None and np.isinf(confidence).any():
        raise SessionFileError(path, "confidence", "holds infinity")


def _check_declared_size(path: Path, zf: zipfile.ZipFile, key: str) -> None:
    """Read a member's .npy header and refuse a shape that needs more bytes than the member holds.

    numpy allocates the whole declared array before reading a zip member's data, so a 1 KB file
    whose header says (1e11, 8, 2) would raise MemoryError (or take all the memory) before its
    truncated data could be noticed. Versions other than 1.0/2.0 are left to numpy.
    """
    names = set(zf.namelist())
    name = key + ".npy" if key + ".npy" in names else key
    info = zf.getinfo(name)
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            return
        available = info.file_size - fh.tell()
    if dtype.hasobject:  # pickled, not raw: np.load refuses it with its own message
        return
    need = math.prod(shape) * dtype.itemsize
    if need > available:
        raise SessionFileError(
            path,
            key,
            f"header declares shape {shape} of {dtype} ({need} bytes) but the member holds {available}",
        )


def load_session(path: str | Path) -> SessionData:
    """Read and validate one `.npz` session; raises SessionFileError naming the file and key."""
    path = Path(path)
    if not path.is_file():
        raise SessionFileError(path, None, "file not found")
    try:
        npz = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # EOFError: an empty file
        raise SessionFileError(path, None, f"not a readable .npz file ({exc})") from None
    if not isinstance(npz, np.lib.npyio.NpzFile):  # a single .npy array, whatever its name
        raise SessionFileError(path, None, f"not an .npz archive (a single {type(npz).__name__})")
    with npz:
        for key in REQUIRED_KEYS:
            if key not in npz.files:
                raise SessionFileError(path, key, f"required key missing (file has {sorted(npz.files)})")
        raw: dict[str, np.ndarray] = {}
        for k in npz.files:
            try:
                _check_declared_size(path, npz.zip, k)
                value = npz[k]
            except SessionFileError:
                raise
            except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
                # an object array that would need pickle, a corrupt member, a truncated file
                raise SessionFileError(path, k, f"unreadable array ({exc})") from None
            except MemoryError:  # a header the size check could not see through (a lying zip entry)
                raise SessionFileError(path, k, "array too large to load") from None
            if not isinstance(value, np.ndarray):  # a member that is not in .npy format
                raise SessionFileError(path, k, "not a .npy array")
            raw[k] = value
    nodes = raw["nodes"]
    if nodes.dtype.kind != "f":
        raise SessionFileError(path, "nodes", f"dtype {nodes.dtype}, expected float32")
    labels = raw["labels"]
    if labels.dtype.kind not in "iu":
        raise SessionFileError(path, "labels", f"dtype {labels.dtype}, expected int16")
    classes_arr = raw["classes"]
    if classes_arr.dtype.kind not in "US" or classes_arr.ndim != 1:
        raise SessionFileError(
            path, "classes", f"expected a 1-D string array, got {classes_arr.dtype} {classes_arr.shape}"
        )
    try:  # a bytes (S) array holds ASCII names: decode them, never keep "b'cut'"
        classes = [c.decode("ascii") if isinstance(c, bytes) else str(c) for c in classes_arr.tolist()]
    except UnicodeDecodeError as exc:
        raise SessionFileError(path, "classes", f"names are not ASCII ({exc})") from None
    fps_arr = raw["fps"]
    if fps_arr.shape not in ((), (1,)) or fps_arr.dtype.kind not in "fiu":
        raise SessionFileError(path, "fps", f"expected a numeric scalar, got {fps_arr.dtype} {fps_arr.shape}")
    fps = float(fps_arr.reshape(()))
    confidence = raw.get("confidence")
    if confidence is not None and confidence.dtype.kind != "f":
        raise SessionFileError(path, "confidence", f"dtype {confidence.dtype}, expected float32")
    meta: dict[str, Any] = {}
    if "meta" in raw:
        try:
            meta = json.loads(str(raw["meta"].reshape(())))
        except (json.JSONDecodeError, ValueError) as exc:
            raise SessionFileError(path, "meta", f"not a JSON string ({exc})") from None
        except RecursionError:  # "[[[[..." nested deeper than the interpreter's stack
            raise SessionFileError(path, "meta", "JSON nested too deeply") from None
        if not isinstance(meta, dict):
            raise SessionFileError(path, "meta", "JSON must be an object")
    nodes = nodes.astype(np.float32, copy=False)
    if confidence is not None:
        confidence = confidence.astype(np.float32, copy=False)
    # check the labels as stored, before the int16 cast could wrap one into range (65538 -> 2)
    _check_arrays(path, nodes, labels, classes, fps, confidence)
    labels = labels.astype(np.int16, copy=False)
    return SessionData(nodes=nodes, labels=labels, classes=classes, fps=fps, confidence=confidence, meta=meta)


def save_session(path: str | Path, data: SessionData) -> Path:
    """Write `data` as a compressed `.npz`; returns the path written.

    The file is complete or absent (or the old one), never a truncated archive under the real
    name: an interrupted `teleop synth` left one, and a dataset holding it is refused whole.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {
        "nodes": data.nodes.astype(np.float32),
        "labels": data.labels.astype(np.int16),
        "classes": np.asarray(data.classes, dtype=str),
        "fps": np.float64(data.fps),
    }
    if data.confidence is not None:
        arrays["confidence"] = data.confidence.astype(np.float32)
    if data.meta:
        arrays["meta"] = np.asarray(json.dumps(data.meta, sort_keys=True))
    # Compressed in memory first: numpy's savez leaves its ZipFile unclosed when interrupted, and
    # its __del__ then wrote to the closed file ("Exception ignored ... seek of closed file").
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_with(path, lambda fh: fh.write(buf.getbuffer()))
