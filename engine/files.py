"""Writing a file so that a reader never sees half of it, and a failed write leaves the old one."""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

from mocaprec.engine.errors import MocapError


def write_atomically(
    path: str | Path,
    write: Callable[[BinaryIO], None],
    what: str = "the file",
    error: type[MocapError] = MocapError,
) -> Path:
    """Call ``write`` on a temp file in ``path``'s folder, flush it to disk, then rename it
    over ``path``, with an ordinary file's mode (not mkstemp's 0600). A folder that takes
    no file raises ``error`` ("cannot write ``what``"); an error while writing leaves
    ``path`` as it was, removes the temp file and propagates."""

    def into(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            write(fh)

    return replace_atomically(path, into, what, error)


def replace_atomically(
    path: str | Path,
    produce: Callable[[Path], None],
    what: str = "the file",
    error: type[MocapError] = MocapError,
) -> Path:
    """:func:`write_atomically` for a writer that takes a path (faiss's ``write_index``):
    ``produce`` writes the temp file by its name."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise error(f"{path}: cannot write {what}: {exc.strerror or exc}") from exc
    os.close(fd)
    try:
        produce(Path(tmp))
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except OSError as exc:  # a full disk, a file made immutable: one line naming it
        Path(tmp).unlink(missing_ok=True)
        raise error(f"{path}: cannot write {what}: {exc.strerror or exc}") from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


@contextlib.contextmanager
def one_writer(
    path: str | Path,
    waiting: Callable[[str], None],
    error: type[MocapError] = MocapError,
) -> Iterator[None]:
    """Hold the write lock of ``path`` (an advisory ``flock`` on ``.<name>.lock`` beside it)
    while the block runs: a second writer of the same file waits, said once through
    ``waiting``, and then reads what the first wrote, so neither's change is lost. The lock
    goes with the process, however it ends (``kill -9`` included)."""
    path = Path(path)
    lock = path.with_name(f".{path.name}.lock")
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise error(f"{path}: cannot take its write lock {lock}: {exc.strerror or exc}") from exc
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            waiting(f"{path} is being written by another mocaprec: waiting for it")
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # and with it the lock
