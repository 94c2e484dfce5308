"""Crash-safe file writes shared by the data set, caches, reports and saved models, and the
one place that turns operating-system faults (disk full, read-only, permission, a file where a
folder is needed) into a :class:`cflab.exceptions.StorageError` that says what was written."""

from __future__ import annotations

import errno
import os
from pathlib import Path

from cflab.exceptions import StorageError

__all__ = ["quick_from_env", "atomic_write_bytes", "atomic_write_text", "storage_error",
           "check_writable_dir", "check_writable_file", "TMP_SUFFIX"]

#: Suffix of the temporary files :func:`atomic_write_bytes` renames into place.
TMP_SUFFIX = ".tmp"

_HINTS = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exhausted",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.ENOTDIR: "a path component is a file, not a folder",
    errno.EISDIR: "the path is a folder, not a file",
    errno.EEXIST: "a file of that name is in the way",
}


def storage_error(exc: OSError, what: str, path: str | Path | None = None) -> StorageError:
    """A :class:`StorageError` for ``exc`` raised while ``what`` (e.g. "writing sample 57"),
    naming the file and the cause in words."""
    if isinstance(exc, StorageError):
        return exc
    path = path if path is not None else exc.filename
    if exc.errno is None:  # an OSError raised with a message only
        return StorageError(0, f"{what}: {exc}", str(path) if path is not None else None)
    cause = _HINTS.get(exc.errno, exc.strerror or type(exc).__name__)
    return StorageError(exc.errno, f"{what}: {cause} ({exc.strerror or exc})",
                        str(path) if path is not None else None)


def _write_fsynced(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path``, flushed and fsync'ed."""
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def _discard(path: Path) -> None:
    """Remove ``path`` if it exists; a failure to remove it is ignored (cleanup after an error)."""
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a crash leaves the old file or the new one, never half:
    a temporary file beside it, flushed and fsync'ed, then renamed over it. On an OS error the
    temporary file is removed and :class:`StorageError` raised."""
    path = Path(path)
    tmp = path.with_name(path.name + TMP_SUFFIX)
    try:
        _write_fsynced(tmp, data)
        os.replace(tmp, path)
    except OSError as exc:
        _discard(tmp)
        raise storage_error(exc, f"writing {path}", path) from None


def atomic_write_text(path: str | Path, text: str) -> None:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))


def check_writable_dir(path: str | Path, what: str = "output folder") -> Path:
    """Make sure ``path`` is a folder we can write into, or can be created as one, before long
    work: writes and removes a probe file in it (or in its nearest existing parent, creating
    nothing). Raises :class:`StorageError` (a file in the way, read-only, no permission, ...)."""
    path = Path(path)
    probe_dir = path
    while not probe_dir.exists():
        if probe_dir.parent == probe_dir:
            break
        probe_dir = probe_dir.parent
    if not probe_dir.is_dir():
        what_is = "is" if probe_dir == path else f"would be inside {probe_dir}, which is"
        raise StorageError(errno.ENOTDIR, f"{what} {path} {what_is} a file, not a folder",
                           str(probe_dir))
    probe = probe_dir / f".cflab-write-test-{os.getpid()}{TMP_SUFFIX}"
    try:
        _write_fsynced(probe, b"ok")
        probe.unlink()
    except OSError as exc:
        _discard(probe)
        raise storage_error(exc, f"cannot write the {what} {path}", probe_dir) from None
    return path


def check_writable_file(path: str | Path, what: str = "output file") -> Path:
    """Make sure ``path`` can be written (its folder writable, the path not a folder)."""
    path = Path(path)
    if path.is_dir():
        raise StorageError(errno.EISDIR, f"{what} {path} is a folder, not a file", str(path))
    check_writable_dir(path.parent if str(path.parent) else Path("."), f"folder of the {what}")
    return path


def quick_from_env(default: bool = False) -> bool:
    """``True`` when the environment variable ``CFLAB_QUICK`` is ``1`` (``true``, ``yes``):
    how ``make reproduce QUICK=1`` and ``CFLAB_QUICK=1 jupyter lab`` switch every notebook's
    ``QUICK`` parameter without editing it. Unset or empty: ``default``; anything else is an
    error naming the value.

    >>> import os; os.environ["CFLAB_QUICK"] = "1"; quick_from_env()
    True
    >>> del os.environ["CFLAB_QUICK"]; quick_from_env()
    False
    """
    text = os.environ.get("CFLAB_QUICK", "").strip().lower()
    if not text:
        return default
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"CFLAB_QUICK must be 1 or 0 (true/false), got {text!r}")
