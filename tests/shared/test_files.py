"""atomic_open: the file is the old one or the new one, never a half-written one."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from shared.files import atomic_open, atomic_write_text


def test_an_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "summary.json"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_open(path, "w") as fh:
        fh.write("half of the new")
        raise KeyboardInterrupt
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_a_clean_write_replaces_the_file_with_the_usual_permissions(tmp_path: Path) -> None:
    path = atomic_write_text(tmp_path / "new.json", "{}")
    assert path.read_text() == "{}"
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    with atomic_open(path, "wb") as fh:
        fh.write(b"[]")
    assert path.read_bytes() == b"[]" and len(list(tmp_path.iterdir())) == 1


def test_a_symlinked_path_writes_through_the_link(tmp_path: Path) -> None:
    """os.replace onto a symlink replaced the link with a file: the target kept the old data."""
    target = tmp_path / "real" / "checkpoint.pt"
    target.parent.mkdir()
    target.write_bytes(b"old")
    link = tmp_path / "checkpoint.pt"
    link.symlink_to(target)
    with atomic_open(link, "wb") as fh:
        fh.write(b"new")
    assert link.is_symlink() and target.read_bytes() == b"new"


def test_a_read_only_file_is_refused_not_replaced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A rename replaced a file the user may not write (open(path, "w") refused it). The mode
    check is os.access's; it is stubbed so the test means the same when run as root."""
    path = tmp_path / "frozen.json"
    path.write_text("keep")
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == path else real(p, m))
    with pytest.raises(PermissionError, match="not writable"):
        atomic_write_text(path, "new")
    assert path.read_text() == "keep" and len(list(tmp_path.iterdir())) == 1


def test_save_figure_is_whole_or_absent_and_follows_the_suffix(tmp_path: Path) -> None:
    """Plots (confusion.png, the ablation and session previews) were savefig'd onto the real
    name: a Ctrl-C mid-write left half a PNG that passed for the run's figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from shared.files import save_figure

    class Interrupted:
        def savefig(self, fh, format: str, dpi: int) -> None:
            fh.write(b"\x89PNG half")
            raise KeyboardInterrupt

    old = tmp_path / "confusion.png"
    old.write_bytes(b"the earlier figure")
    with pytest.raises(KeyboardInterrupt):
        save_figure(Interrupted(), old, dpi=100)
    assert old.read_bytes() == b"the earlier figure"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["confusion.png"]

    fig = plt.figure()
    try:
        assert save_figure(fig, tmp_path / "plot.svg", dpi=50).read_bytes().lstrip().startswith(b"<?xml")
        assert save_figure(fig, tmp_path / "noext", dpi=50).read_bytes().startswith(b"\x89PNG")
    finally:
        plt.close(fig)
