"""Writing outputs atomically: write beside the target under a temporary name, then rename.

Every command's outputs go through here, so a killed or failed run never leaves a truncated file where a
complete one is expected; the previous version stays valid until the new one is whole. A write that fails
on a full disk is reported as one ``OSError(ENOSPC)`` naming the file and the space left: ``torch.save``
says only "unexpected pos" there.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = [
    "LOW_SPACE",
    "atomic_folder",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "disk_full_error",
    "make_folder",
]

LOW_SPACE = 64 * 2**20  # bytes free after a failed write below which the disk is taken to be full


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def disk_full_error(path: Path, exc: BaseException) -> OSError | None:
    """The one-line error for a write of ``path`` that failed with ``exc`` on a full disk, else None.

    Full means ``ENOSPC``, or any other failure while less than :data:`LOW_SPACE` is free beside ``path``
    (libraries such as ``torch.save`` lose the errno).
    """
    if not isinstance(exc, Exception):  # KeyboardInterrupt and the like stay what they are
        return None
    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        free = None
    if not (isinstance(exc, OSError) and exc.errno == errno.ENOSPC) and (free is None or free >= LOW_SPACE):
        return None
    left = "" if free is None else f" ({free / 2**20:.0f} MiB free)"
    return OSError(errno.ENOSPC, f"no space left on the device to write {path}{left}; nothing of it was kept")


def _fail(path: Path, exc: BaseException, remove: Callable[[], None]) -> None:
    """After a failed write of ``path``: remove the partial output, raising the full-disk error in ``exc``'s
    place where it is one (the free space measured before the removal frees the partial file's)."""
    full = disk_full_error(path, exc)
    remove()
    if full is not None:
        raise full from exc


def make_folder(folder: str | Path) -> Path:
    """``mkdir -p``, but a file standing where a folder must be is named ("[Errno 17] File exists" was all
    ``Path.mkdir`` said, without saying which part of the path)."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        blocker = next((p for p in (folder, *folder.parents) if p.exists() and not p.is_dir()), folder)
        raise NotADirectoryError(f"cannot make the folder {folder}: {blocker} is a file") from None
    return folder


def atomic_write(path: str | Path, write: Callable[[Path], None], fsync: bool = False) -> None:
    """Call ``write(tmp)`` for a temporary file beside ``path``, then rename it over ``path``.

    ``fsync`` flushes the file to disk before the rename (checkpoints). The file gets the permissions of
    an ordinary new file (``mkstemp`` would leave 0600).
    """
    path = Path(path)
    make_folder(path.parent)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        if fsync:
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException as exc:
        _fail(path, exc, lambda: tmp.unlink(missing_ok=True))
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    atomic_write(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


@contextmanager
def atomic_folder(path: str | Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``path`` to fill; when the block ends normally it replaces ``path``
    (a folder already there is removed first), and when it raises it is removed. So a folder at ``path``
    is always complete (a model folder, a decoded video). The folder and its files get the permissions of
    ordinary new ones (``mkdtemp`` would leave the folder 0700)."""
    path = Path(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        mask = _umask()
        for f in tmp.iterdir():
            os.chmod(f, 0o666 & ~mask)
        os.chmod(tmp, 0o777 & ~mask)
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException as exc:
        _fail(path, exc, lambda: shutil.rmtree(tmp, ignore_errors=True))
        raise
