"""Room on disk for a run file: how much is left, a reserve kept for the end,
and what a failed write means.

HDF5 (h5py 3.16, HDF5 2.0) does not survive running out of room: after a
flush that fails, closing the file, and even the library's own teardown at
exit, crash the process (exit 139), and the writes it did make can leave a
file that no longer opens. A flush that failed writing samples succeeds when
retried once there is room again; one that failed inside the metadata cache
refuses every later flush. So the run writer never lets HDF5 meet a full disk
if it can help it: before it writes a block of samples it checks that the
block fits (:func:`available_bytes`), and it keeps a :class:`Reserve` file
beside the run, released when the run has to stop, which gives the last
writes (the samples already buffered, the step's and the run's status) the
room they need. See docs/replay-and-resume.md#a-full-disk.
"""

from __future__ import annotations

import errno
import os
import re
import resource
from pathlib import Path

from common.files import OutputError, create_new

_ERRNO = re.compile(r"errno = (\d+)")
_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def available_bytes(path: Path, keep: int = 0) -> tuple[int, str]:
    """How many more bytes the file at ``path`` can grow by, and what bounds
    it: the free space of its file system for this user, or the process's
    file-size limit (``ulimit -f``), less ``keep`` (a reserve file holds room
    on the disk, not under the file's own size limit)."""
    st = os.statvfs(path.parent)
    room, bound = st.f_bavail * st.f_frsize, f"free on the file system of {path.parent}"
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY:
        under_limit = limit - (path.stat().st_size if path.exists() else 0) - keep
        if under_limit < room:
            room, bound = under_limit, f"left under the file-size limit of {megabytes(limit)} (ulimit -f)"
    return max(room, 0), bound


def megabytes(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def write_problem(path: Path, exc: BaseException) -> str:
    """A failed write of ``path`` in words: ``disk full: ...`` when it ran out
    of room (h5py reports the errno only in its message)."""
    code = getattr(exc, "errno", None)
    if code is None and (m := _ERRNO.search(str(exc))):
        code = int(m.group(1))
    if code in _SPACE:
        return f"disk full: {path} cannot grow ({os.strerror(code)})"
    return f"cannot write {path}: {os.strerror(code) if code else f'{type(exc).__name__}: {exc}'}"


class Reserve:
    """``size`` bytes of room held in a hidden file at ``path`` (random bytes, so
    that no file system stores them sparse or compressed) until released."""

    def __init__(self, path: Path, size: int, doing: str = "write a run"):
        self.path = path
        self.size = size
        self.path.unlink(missing_ok=True)  # one left by a killed process
        try:
            create_new(path, os.urandom(size))
        except OutputError:
            room, bound = available_bytes(path)
            if room >= size:
                raise
            raise OutputError(f"disk full: {megabytes(room)} {bound}; to {doing} the bench needs at least "
                              f"{megabytes(2 * size)}") from None

    def release(self) -> None:
        self.path.unlink(missing_ok=True)
