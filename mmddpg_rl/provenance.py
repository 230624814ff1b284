"""Which code produced a result: the checkout's git commit, and whether it had local changes."""

from __future__ import annotations

import subprocess
from functools import lru_cache

from .config import PROJECT_ROOT


@lru_cache(maxsize=1)
def git_commit() -> tuple[str | None, bool]:
    """``(HEAD of the project checkout, whether tracked files differ from it)``; ``(None,
    False)`` outside a git checkout (e.g. an installed wheel)."""
    def git(*args):
        return subprocess.run(["git", "-C", str(PROJECT_ROOT), *args], capture_output=True,
                              text=True, check=True, timeout=10).stdout.strip()

    try:
        head = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None, False
    return head, dirty


def commit_tags() -> dict[str, str]:
    """Run tags that name the code: ``git_commit`` and ``git_dirty`` (none outside git)."""
    head, dirty = git_commit()
    return {} if head is None else {"git_commit": head, "git_dirty": str(dirty).lower()}
