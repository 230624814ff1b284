"""Which code produced a result: the checkout's git commit, and whether it had local changes."""

from __future__ import annotations

import json
import platform
import re
import subprocess
import sys
from functools import lru_cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from .config import PROJECT_ROOT


def checkout_state(root: str | Path) -> tuple[str | None, tuple[str, ...]]:
    """``(HEAD of the checkout at root, the tracked files that differ from it)``, staged or
    not, sorted; ``(None, ())`` outside a git checkout (e.g. an installed wheel). The files
    are recorded beside ``dirty: true`` so that a result started beside other work says
    which files were not committed (a study piece's results, a README), not only that
    some were."""
    def git(*args):
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                              text=True, check=True, timeout=10).stdout

    try:
        head = git("rev-parse", "HEAD").strip()
        entries = git("status", "--porcelain", "-z", "--untracked-files=no").split("\0")
    except (OSError, subprocess.SubprocessError):
        return None, ()
    paths, i = [], 0
    while i < len(entries):
        if len(entries[i]) > 3:
            paths.append(entries[i][3:])
            if entries[i][0] in "RC":  # a rename or copy: its source path comes next
                i += 1
        i += 1
    return head, tuple(sorted(set(paths)))


@lru_cache(maxsize=1)
def git_state() -> tuple[str | None, tuple[str, ...]]:
    """:func:`checkout_state` of the project checkout, read once per process: what a
    process records is the code it started from, whatever is committed while it runs."""
    return checkout_state(PROJECT_ROOT)


def dirty_fields(changed: tuple[str, ...]) -> dict:
    """A provenance stamp's ``dirty`` flag and, when set, the ``changed`` files it follows
    from (:func:`checkout_state`'s second item)."""
    return {"dirty": bool(changed), **({"changed": list(changed)} if changed else {})}


def git_commit() -> tuple[str | None, bool]:
    """``(HEAD of the project checkout, whether tracked files differ from it)``; ``(None,
    False)`` outside a git checkout."""
    head, changed = git_state()
    return head, bool(changed)


def commit_tags() -> dict[str, str]:
    """Run tags that name the code: ``git_commit`` and ``git_dirty`` (none outside git)."""
    head, dirty = git_commit()
    return {} if head is None else {"git_commit": head, "git_dirty": str(dirty).lower()}


#: the packages whose versions decide a result's numbers (issue 32)
PACKAGES = ("torch", "torchrl", "tensordict", "gymnasium", "mujoco", "numpy")


@lru_cache(maxsize=1)
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else ``platform``), or ``unknown``."""

    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


@lru_cache(maxsize=1)
def environment() -> dict[str, str]:
    """What ran the code besides the code itself: Python's and each of ``PACKAGES``'
    versions (``unknown`` for one not installed) and the CPU model. No paths: published
    files carry it (``run.json``, a bundle's manifest)."""

    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "unknown"
    out["cpu"] = cpu_model()
    return out


def version_tags() -> dict[str, str]:
    """The run tag ``versions``: ``environment()`` as JSON, set when a run starts, so that
    the install that trained it travels with it (a bundle's ``run.json`` has it as
    ``versions``, the report and CLAIMS.md print it)."""
    return {"versions": json.dumps(environment())}


def public_command(argv: list[str] | None = None) -> str:
    """The command line of this process as it may be published: every absolute path in it
    (an argument, a value, a path inside a URI or a list) replaced by its path relative to
    the project, or ``<path>`` outside it, so no machine's directories travel with a result
    (``sqlite:////home/me/mlflow.db`` becomes ``sqlite:<path>``)."""

    argv = list(sys.argv if argv is None else argv)
    root = PROJECT_ROOT.resolve()

    def public(match: re.Match) -> str:
        try:
            return Path(match.group(2)).resolve().relative_to(root).as_posix()
        except (ValueError, OSError):
            return "<path>"

    # a run of slashes and what follows up to a separator, at the start or after = : ' " , [
    pattern = re.compile(r"""(^|(?<=[=:'",\[]))(/+[^\s'",\]\[]*)""")
    return " ".join(["python", *(pattern.sub(public, a) for a in argv)])
