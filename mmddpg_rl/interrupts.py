"""A stop signal never lands inside a tracking-store call.

Python runs a signal handler between two bytecodes of whatever the main thread is doing. An
exception raised there in the middle of SQLAlchemy can leave a SQLite connection holding
its read lock, and then the one write that matters, marking the run KILLED, fails with
"database is locked" (seen in CI: SIGTERM while a run was being opened). Store calls run
:func:`shielded`; a stop requested meanwhile is raised when the outermost one returns.
"""

from __future__ import annotations

from contextlib import contextmanager

_depth = 0
_pending: BaseException | None = None


@contextmanager
def shielded():
    """No :func:`stop_now` exception is raised inside; the first one is raised at the end."""
    global _depth, _pending
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0 and _pending is not None:
            exc, _pending = _pending, None
            raise exc


def stop_now(exc: BaseException) -> None:
    """Raise ``exc`` (from a signal handler): at once, or at the end of the shielded call."""
    global _pending
    if _depth:
        _pending = _pending or exc
        return
    raise exc
