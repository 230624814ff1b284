"""Files written so that a reader, or a process killed mid-write, sees the old version or
the new one and never half of either; and the hash that tells two files apart. The one copy
of each for the library (bundles, replays, the report's cache, checkpoints, attack results).

A file or directory is written under a hidden sibling named after the writing process
(``.<name>.<pid>.tmp``, the name ``bundle_format.TEMP`` recognises, so what a killed writer
left is swept by ``bundle_write.sweep_temporaries``) and renamed over the target at the end.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temporary_name(path: Path, suffix: str = "tmp") -> Path:
    """The hidden sibling ``path`` is written under before it is swapped in."""
    return path.with_name(f".{path.name}.{os.getpid()}.{suffix}")


def remove(path: Path) -> None:
    """``path`` gone, whether a file, a link or a directory (never following a link)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def swap_in(tmp: Path, path: Path, *, keep_theirs: bool = False) -> None:
    """Rename ``tmp`` over ``path``. A directory ``path`` is moved aside first and removed
    after (``os.replace`` cannot replace a non-empty directory), so a kill leaves the old
    directory or the new one. ``keep_theirs``: when another process has put its own
    ``path`` in place meanwhile (the same content, computed twice), keep it and drop ours."""
    old = temporary_name(path, "old") if tmp.is_dir() and not tmp.is_symlink() else None
    if old is not None and path.is_dir() and not path.is_symlink():
        try:
            os.replace(path, old)
        except FileNotFoundError:  # another writer moved it aside first
            pass
    try:
        os.replace(tmp, path)
    except OSError:
        if old is not None and os.path.lexists(old) and not os.path.lexists(path):
            os.replace(old, path)  # the directory moved aside goes back: never none at all
        if not keep_theirs:
            raise
        remove(tmp)
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


@contextmanager
def atomic_path(path: str | Path, *, keep_theirs: bool = False) -> Iterator[Path]:
    """A fresh temporary sibling of ``path`` for the block to write (a file, or a directory
    it creates), swapped in when the block ends (``swap_in``), removed if the block raises."""
    path = Path(path)
    tmp = temporary_name(path)
    remove(tmp)
    try:
        yield tmp
        swap_in(tmp, path, keep_theirs=keep_theirs)
    except BaseException:
        remove(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def sha256(path: str | Path) -> str:
    """The file's SHA-256, read in 4 MiB chunks (checkpoints' replay buffers are large)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            h.update(chunk)
    return h.hexdigest()


__all__ = ["atomic_path", "atomic_write_text", "remove", "sha256", "swap_in", "temporary_name"]
