"""Files that are either absent (or their old selves) or complete: written beside the target
under a temporary name, flushed to the disk, renamed over the target, and the folder flushed
so that the rename itself survives a power cut (rename(2) is atomic within one file system).

The temporary name is ``.<name>.<random>.part<suffix>``: hidden, and ending in the target's own
suffix so that writers that choose their format from the name (matplotlib, xarray) write the
same format into it as into the target.
"""

from __future__ import annotations

import os
import secrets
import tempfile
from pathlib import Path

from acq.errors import PolecalError

__all__ = ["OutputError", "atomic_write_bytes", "atomic_write_text", "discard", "fsync_dir", "publish",
           "temp_beside", "temp_name", "temps_of"]


class OutputError(PolecalError):
    """An output file or folder cannot be written; the message names it and why."""


def fsync_dir(folder: str | os.PathLike) -> None:
    """Flush a folder's entries (a new or renamed file in it) to the disk; a no-op where the
    platform or file system cannot open or flush a folder."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temp_name(target: str | os.PathLike) -> Path:
    """A fresh temporary name in ``target``'s folder (module docstring); the file is not created."""
    target = Path(target)
    return target.with_name(f".{target.name}.{secrets.token_hex(4)}.part{target.suffix}")


def temps_of(target: str | os.PathLike) -> list[Path]:
    """The temporary files (:func:`temp_name`, :func:`temp_beside`) beside ``target`` now: a writer's
    that was stopped before it renamed them."""
    from glob import escape

    target = Path(target)
    return sorted(target.parent.glob(f".{escape(target.name)}.*.part{escape(target.suffix)}"))


def temp_beside(target: str | os.PathLike) -> Path:
    """Create an empty temporary file in ``target``'s folder (module docstring) and return its path.

    Raises :class:`OutputError` naming the folder when it does not exist or cannot be written.
    """
    target = Path(target)
    folder = target.parent
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=f".{target.name}.", suffix=f".part{target.suffix}")
    except FileNotFoundError:
        raise OutputError(f"{target}: folder {folder} does not exist") from None
    except NotADirectoryError:
        raise OutputError(f"{target}: {folder} is not a folder") from None
    except OSError as exc:
        raise OutputError(f"{target}: cannot write in folder {folder} ({exc.strerror or exc})") from None
    os.close(fd)
    return Path(name)


def _mode_for(target: Path) -> int:
    """The target's present permissions, or those a new file gets under the process umask."""
    try:
        return target.stat().st_mode & 0o7777
    except OSError:
        umask = os.umask(0o022)
        os.umask(umask)
        return 0o666 & ~umask


def publish(temp: str | os.PathLike, target: str | os.PathLike, *, mode: int | None = None) -> Path:
    """Flush ``temp`` to the disk, give it permissions ``mode`` (default: the target's present
    ones, or a new file's), rename it over ``target`` and flush the folder; returns ``target``.
    On failure ``temp`` is removed and :class:`OutputError` names the target."""
    temp, target = Path(temp), Path(target)
    try:
        with open(temp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(temp, _mode_for(target) if mode is None else mode)
        os.replace(temp, target)
    except OSError as exc:
        discard(temp)
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from None
    fsync_dir(target.parent)
    return target


def discard(temp: str | os.PathLike) -> None:
    """Remove a temporary file if it is there."""
    try:
        os.unlink(temp)
    except FileNotFoundError:
        pass
    except IsADirectoryError:  # a writer replaced it with a folder (it never should)
        pass


def atomic_write_bytes(target: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` as the whole new content of ``target`` (module docstring); returns ``target``."""
    temp = temp_beside(target)
    try:
        with open(temp, "wb") as fh:
            fh.write(data)
    except OSError as exc:
        discard(temp)
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from None
    return publish(temp, target)


def atomic_write_text(target: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    return atomic_write_bytes(target, text.encode("utf-8"))
