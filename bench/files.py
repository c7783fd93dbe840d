"""Output files: every file the bench writes for a user goes through here.

A file is either absent, its old version, or complete: it is written under a
hidden temporary name in its folder, flushed and fsynced, given the mode the
user's umask asks for (``mkstemp`` alone would leave it 0600), then renamed
into place and the folder fsynced. :func:`create_new` never replaces an
existing file (records are immutable). Failures (full disk, read-only
folder, a folder that is a file) raise :class:`OutputError`, which names the
file and the cause, and leave nothing half-written behind.
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from bench.errors import BenchError

_UMASK_LOCK = threading.Lock()


class OutputError(BenchError):
    """A file the bench had to write could not be written; nothing was left half-written."""


def _umask() -> int:
    # the only portable way to read the umask is to set it and put it back
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def fsync_directory(folder: str | Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def ensure_folder(folder: str | Path) -> Path:
    """Create ``folder`` (and its parents) or say clearly why it cannot be."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"{folder}: exists and is not a folder") from None
    except OSError as exc:
        raise OutputError(f"{folder}: cannot create the folder ({exc.strerror or exc})") from None
    if not folder.is_dir():
        raise OutputError(f"{folder}: exists and is not a folder")
    return folder


def _describe(exc: OSError) -> str:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "no space left on the device"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "permission denied (read-only folder?)"
    return exc.strerror or str(exc)


def _write_temporary(path: Path, data: bytes) -> Path:
    ensure_folder(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written: {_describe(exc)}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OutputError(f"{path}: cannot be written: {_describe(exc)}") from None
        raise
    return Path(tmp)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path``, replacing an older version only once the new one is on disk."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, not a file")
    tmp = _write_temporary(path, data)
    try:
        os.replace(tmp, path)
        fsync_directory(path.parent)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot be written: {_describe(exc)}") from None
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def json_text(document: dict) -> str:
    """The one JSON form of the bench's documents: indented, NaN refused (it is not JSON)."""
    return json.dumps(document, indent=2, allow_nan=False) + "\n"


def write_json_atomic(path: str | Path, document: dict) -> Path:
    return write_text_atomic(path, json_text(document))


def create_new(path: str | Path, data: bytes) -> Path:
    """Write a new file at ``path``; raises :class:`OutputError` if one exists
    (it is never replaced) or it cannot be stored."""
    path = Path(path)
    tmp = _write_temporary(path, data)
    try:
        os.link(tmp, path)  # atomic and exclusive: fails if path exists
        fsync_directory(path.parent)
    except FileExistsError:
        raise OutputError(f"{path}: exists already and is never replaced") from None
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written: {_describe(exc)}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return path


@contextmanager
def open_atomic(path: str | Path, mode: str = "w") -> Iterator:
    """A file object for writing ``path`` in pieces (a large CSV): the file
    appears, complete, only when the block ends without an error."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, not a file")
    ensure_folder(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise OutputError(f"{path}: cannot be written: {_describe(exc)}") from None
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
        fsync_directory(path.parent)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise OutputError(f"{path}: cannot be written: {_describe(exc)}") from None
        raise
