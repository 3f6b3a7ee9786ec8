"""Atomic file writes: nothing already written is ever left half-written.

Every writer of results, datasets and checkpoints goes through :func:`atomic_write`: the
content goes to a temporary file in the destination folder, is flushed to disk, and only then
renamed over the destination (``os.replace`` is atomic on POSIX and Windows), so a crash or a
Ctrl-C leaves either the old file or the new one, never a torn one. A command that writes many
files notes the folders it is about to create (:func:`missing_folders`) and removes them again
when it fails, so a failure leaves no partial output.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_write", "write_text_atomic", "write_json_atomic", "link_atomic", "missing_folders"]


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **open_kwargs: Any) -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; rename it onto ``path`` on success.

    Args:
        path: destination file; its folder is created if missing.
        mode: ``"w"`` (text) or ``"wb"`` (binary).

    On an exception inside the block the temporary file is removed and ``path`` is untouched.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    # mkstemp creates 0600; give the file the mode a plain open() would (0666 minus umask)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        with os.fdopen(fd, mode, **open_kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(text)
    return Path(path)


def write_json_atomic(path: str | os.PathLike, obj: Any, indent: int = 2) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically (``inf``/``NaN`` are written as null)."""
    return write_text_atomic(path, json.dumps(_finite_or_none(obj), indent=indent) + "\n")


def link_atomic(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Give the finished file ``src`` a second name ``dst``, atomically; returns ``dst``.

    A hard link where the file system has them (no second copy on disk: a run's ``last.pth``,
    ``iter_*.pth`` and ``final.pth`` of one step are one file), else a copy. Safe because every
    writer here replaces files by rename (:func:`atomic_write`): rewriting ``src`` later gives
    it a new file and leaves ``dst`` as it was.
    """
    import shutil

    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        return dst
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.parent / f".{dst.name}.{os.getpid()}.link.tmp"
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    try:
        try:
            os.link(src, tmp)
        except OSError:  # no hard links here (some network and FAT file systems), or across devices
            shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return dst


def missing_folders(path: str | os.PathLike) -> list[Path]:
    """``path`` and those of its ancestors that do not exist yet, outermost first (empty when
    ``path`` exists): what creating ``path`` makes, and what to remove to undo it."""
    path = Path(os.path.abspath(path))
    missing = []
    while not path.exists() and path != path.parent:
        missing.append(path)
        path = path.parent
    return missing[::-1]


def _finite_or_none(obj: Any) -> Any:
    """JSON has no inf/NaN: replace them by None, recursively."""
    if isinstance(obj, float):
        return obj if obj == obj and obj not in (float("inf"), float("-inf")) else None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    return obj
