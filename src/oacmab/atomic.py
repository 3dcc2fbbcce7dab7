"""Atomic, durable writes of files and directories: the one helper every writer uses.

A file is written to a temporary sibling, flushed and fsynced, then renamed over its final
name, and the parent directory is fsynced, so after a crash (even a power loss) the final name
holds either the old or the new content, whole. A directory is filled under a temporary
name and renamed into place the same way. Modes follow the process umask (0644 / 0755 under
umask 0022), as ``open`` and ``mkdir`` would give.

Every ``OSError`` is re-raised as :class:`~oacmab.errors.StorageError` naming the path, and the
temporary is removed; nothing already at the final name is touched by a failed write.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from .errors import StorageError

__all__ = [
    "TMP_PREFIX",
    "atomic_directory",
    "atomic_write",
    "fsync_dir",
    "storage_error",
    "umask",
]

#: Prefix of every temporary file or directory these helpers create.
TMP_PREFIX = ".tmp-"


def umask() -> int:
    """The process umask (read without changing it for longer than one call)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def fsync_dir(path: str | os.PathLike[str]) -> None:
    """fsync a directory so that renames inside it survive a crash (a no-op where the OS
    cannot open directories, e.g. Windows)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except (PermissionError, IsADirectoryError):  # pragma: no cover - not POSIX
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some filesystems refuse fsync on directories
        pass
    finally:
        os.close(fd)


def storage_error(exc: OSError, path: str | os.PathLike[str], what: str) -> StorageError:
    """``exc`` as a :class:`StorageError` "cannot <what> <path>: <reason>" (one line; its
    ``errno`` is that of ``exc``)."""
    reason = exc.strerror or str(exc)
    error = StorageError(f"cannot {what} {path}: {reason}")
    error.errno = exc.errno  # not .filename: OSError.__str__ would then drop the message
    return error


def atomic_write(
    path: str | os.PathLike[str], write: Callable[[IO[bytes]], object] | bytes | str
) -> Path:
    """Write ``path`` atomically and durably.

    ``write`` is the content (``bytes``, or ``str`` encoded as UTF-8) or a function that
    writes to the open binary file. Returns the final path.
    """
    final = Path(path)
    parent = final.parent
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{final.name}-", dir=parent)
    except OSError as exc:
        raise storage_error(exc, final, "write") from exc
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as fh:
            if isinstance(write, str):
                fh.write(write.encode("utf-8"))
            elif isinstance(write, bytes):
                fh.write(write)
            else:
                write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~umask())  # mkstemp makes 0600; follow the umask like open()
        os.replace(tmp, final)
        fsync_dir(parent)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise storage_error(exc, final, "write") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return final


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Fill a directory that appears at ``path`` whole, or not at all.

    Yields a temporary directory beside ``path``; write the files into it. On a clean exit
    every file in it is fsynced, the directory is renamed to ``path`` (which must not exist)
    and the parent fsynced. On an error the temporary is removed and ``path`` is untouched.
    """
    final = Path(path)
    parent = final.parent
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{final.name}-", dir=parent))
        os.chmod(tmp, 0o777 & ~umask())  # mkdtemp makes 0700; follow the umask like mkdir()
    except OSError as exc:
        raise storage_error(exc, final, "create") from exc
    try:
        yield tmp
        for child in tmp.iterdir():
            if child.is_file():
                with open(child, "rb") as fh:
                    os.fsync(fh.fileno())
        fsync_dir(tmp)
        os.rename(tmp, final)
        fsync_dir(parent)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise storage_error(exc, final, "write") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
