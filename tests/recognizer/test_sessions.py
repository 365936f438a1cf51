"""The keypoint-session file: round trip, and clear errors naming file and key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shared.schemas import ACTION_CLASSES
from shared.sessions import SessionData, SessionFileError, load_session, save_session


def _data(t: int = 12) -> SessionData:
    nodes = np.random.default_rng(0).uniform(0, 1, (t, 8, 2)).astype(np.float32)
    nodes[3, 5] = np.nan
    labels = np.array([-1] * 4 + [2] * (t - 4), dtype=np.int16)
    return SessionData(
        nodes=nodes, labels=labels, fps=20.0, confidence=np.ones((t, 8), np.float32), meta={"op": "a"}
    )


def test_round_trip(tmp_path: Path) -> None:
    d = _data()
    back = load_session(save_session(tmp_path / "s.npz", d))
    np.testing.assert_array_equal(back.nodes, d.nodes)
    np.testing.assert_array_equal(back.labels, d.labels)
    assert back.classes == list(ACTION_CLASSES) and back.fps == 20.0 and back.meta == {"op": "a"}
    assert back.nodes.dtype == np.float32 and back.labels.dtype == np.int16


def _write(path: Path, **arrays: np.ndarray) -> Path:
    base = {
        "nodes": np.zeros((5, 8, 2), np.float32),
        "labels": np.zeros(5, np.int16),
        "classes": np.asarray(ACTION_CLASSES),
        "fps": np.float64(20.0),
    }
    base.update(arrays)
    np.savez(path, **{k: v for k, v in base.items() if v is not None})
    return path


@pytest.mark.parametrize(
    ("key", "arrays", "problem"),
    [
        ("nodes", {"nodes": None}, "missing"),
        ("labels", {"labels": None}, "missing"),
        ("fps", {"fps": None}, "missing"),
        ("classes", {"classes": None}, "missing"),
        ("nodes", {"nodes": np.zeros((5, 7, 2), np.float32)}, "shape"),
        ("nodes", {"nodes": np.zeros((5, 8, 2), np.int32)}, "dtype"),
        ("labels", {"labels": np.zeros(4, np.int16)}, "shape"),
        ("labels", {"labels": np.full(5, 9, np.int16)}, "values"),
        ("labels", {"labels": np.full(5, 65538, np.int32)}, "values"),  # would wrap to 2 as int16
        ("fps", {"fps": np.float64(-1.0)}, "positive"),
        ("confidence", {"confidence": np.zeros((5, 3), np.float32)}, "shape"),
        ("confidence", {"confidence": np.full((5, 8), np.inf, np.float32)}, "infinity"),
        ("meta", {"meta": np.asarray("{not json")}, "JSON"),
    ],
)
def test_rejects_malformed_file_naming_file_and_key(
    tmp_path: Path, key: str, arrays: dict, problem: str
) -> None:
    path = _write(tmp_path / "bad_session.npz", **arrays)
    with pytest.raises(SessionFileError, match=problem) as exc:
        load_session(path)
    assert "bad_session.npz" in str(exc.value) and f"'{key}'" in str(exc.value)
    assert exc.value.key == key


def test_rejects_missing_and_non_npz_files(tmp_path: Path) -> None:
    with pytest.raises(SessionFileError, match="not found"):
        load_session(tmp_path / "nope.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(SessionFileError, match="junk.npz"):
        load_session(junk)
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    with pytest.raises(SessionFileError, match="empty.npz.*not a readable"):
        load_session(empty)
    single = tmp_path / "single.npz"  # one .npy array under an .npz name (np.save appends nothing)
    with open(single, "wb") as f:
        np.save(f, np.zeros((5, 8, 2), np.float32))
    with pytest.raises(SessionFileError, match="single.npz.*not an .npz archive"):
        load_session(single)


def test_bytes_class_names_are_decoded(tmp_path: Path) -> None:
    path = _write(tmp_path / "s.npz", classes=np.asarray(ACTION_CLASSES, dtype="S"))
    assert load_session(path).classes == list(ACTION_CLASSES)


def test_a_corrupt_or_foreign_member_is_named(tmp_path: Path) -> None:
    import zipfile

    path = _write(tmp_path / "s.npz")
    foreign = tmp_path / "foreign.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(foreign, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, b"not npy" if item.filename == "nodes.npy" else src.read(item))
    with pytest.raises(SessionFileError) as exc:
        load_session(foreign)
    assert "foreign.npz" in str(exc.value) and exc.value.key == "nodes"
    # flip bytes inside the stored nodes member: the CRC check fails on read
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("nodes.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 200
    data[start : start + 8] = b"\xff" * 8
    damaged = tmp_path / "damaged.npz"
    damaged.write_bytes(bytes(data))
    with pytest.raises(SessionFileError) as exc:
        load_session(damaged)
    assert "damaged.npz" in str(exc.value) and exc.value.key == "nodes"


def test_deeply_nested_meta_is_a_session_file_error(tmp_path: Path) -> None:
    path = _write(tmp_path / "deep.npz", meta=np.asarray("[" * 100_000 + "]" * 100_000))
    with pytest.raises(SessionFileError, match=r"deep\.npz, key 'meta'"):  # was RecursionError
        load_session(path)


@pytest.mark.parametrize("compress", [False, True])
def test_a_header_declaring_an_absurd_shape_is_refused_before_allocating(
    tmp_path: Path, compress: bool
) -> None:
    import io
    import zipfile

    # a ~1 KB file whose nodes.npy header claims 6.4 TB: np.load raised MemoryError
    hdr = "{'descr': '<f4', 'fortran_order': False, 'shape': (100000000000, 8, 2), }"
    hdr = hdr + " " * (118 - len(hdr)) + "\n"
    path = tmp_path / "huge.npz"
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "w", mode) as z:
        z.writestr(
            "nodes.npy", b"\x93NUMPY\x01\x00" + len(hdr).to_bytes(2, "little") + hdr.encode() + b"\0" * 64
        )
        for k, v in (
            ("labels", np.zeros(5, np.int16)),
            ("classes", np.asarray(ACTION_CLASSES)),
            ("fps", np.float64(20)),
        ):
            b = io.BytesIO()
            np.save(b, v)
            z.writestr(k + ".npy", b.getvalue())
    with pytest.raises(SessionFileError, match=r"huge\.npz, key 'nodes'.*header declares shape"):
        load_session(path)
