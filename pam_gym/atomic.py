"""Files that appear whole or not at all: checkpoints, trained agents, networks, gains, recordings.

A file is written to a temporary name in its own folder (``os.replace`` is atomic only within
one file system), flushed to disk, then renamed over the target, and the folder's entry is
flushed too. Ctrl-C, a crash or a full disk in the middle leaves the previous file as it was
and no temporary file behind.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "write_atomic"]


def _fsync(path: Path, flags: int) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer to create (any writer that takes a path:
    SB3's ``save``, ``pickle``, ``zipfile``); when the block ends without an error the file becomes
    ``path``. Missing parent folders are created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")  # opened by the writer: the umask applies
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"the writer of {path} wrote nothing to {tmp}")
        _fsync(tmp, os.O_RDONLY)  # the data is on disk before the rename makes it the file
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    with contextlib.suppress(OSError):  # some file systems refuse a folder's fsync; the rename stands
        _fsync(path.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` atomically; returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return path
