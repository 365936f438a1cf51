"""Writing a file so that it is either complete or absent, never half-written.

A Ctrl-C (or a crash, or a full disk) in the middle of a write onto the final name leaves a
truncated file that looks like the real one: a session `.npz` that refuses a whole dataset, a
checkpoint that no longer loads. Writing to a temporary file in the same folder and renaming it
over the final name (`os.replace`, atomic on one filesystem) leaves the old file or the new one.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

_UMASK = os.umask(0o022)
os.umask(_UMASK)  # read once at import (the call sets it): mkstemp's 0600 is not what users get


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary sibling of `path` for writing; on a clean exit it replaces `path`, on any
    exception (KeyboardInterrupt included) it is removed and `path` is untouched."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open writes whole files ('wb' or 'w'), got mode {mode!r}")
    path = Path(path)
    if path.is_symlink():  # replace what the link points at, as open(path, "w") would, not the link
        path = path.resolve()
    if path.exists() and not os.access(path, os.W_OK):  # a rename would overwrite a read-only file
        raise PermissionError(f"{path} is not writable")
    text = {} if "b" in mode else {"encoding": "utf-8"}
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    except PermissionError:
        if not path.exists():  # (an existing one is writable: checked above)
            raise
        # a writable file in a folder we may not create files in: write in place, as before
        with open(path, mode, **text) as fh:
            yield fh
        return
    try:
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~_UMASK)
        with os.fdopen(fd, mode, **text) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> Path:
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


def atomic_write_with(path: str | Path, write: Callable[[IO], object]) -> Path:
    """Run `write(fh)` on a binary temporary file that becomes `path` (torch.save, np.savez)."""
    with atomic_open(path, "wb") as fh:
        write(fh)
    return Path(path)


def save_figure(fig: Any, path: str | Path, dpi: int) -> Path:
    """A matplotlib figure saved whole or not at all, in the format its suffix names (PNG when
    it has none): savefig onto the real name leaves half a PNG when interrupted."""
    fmt = Path(path).suffix[1:].lower() or "png"
    return atomic_write_with(path, lambda fh: fig.savefig(fh, format=fmt, dpi=dpi))
