"""``python <recipe> <args>`` for a study's job, forked from this pytest worker's recipe zygote.

A study starts each job as ``$MMDDPG_JOB_PYTHON recipes/<x>.py <overrides>``
(``mmddpg_rl.study.job_python``); ``tests/conftest.py`` points that at this script, so the
suite's study jobs start with the imports done (~6 s each otherwise, a few dozen times a
suite) instead of as fresh interpreters. This process stands in for the job: it hands the
zygote its cwd, environment and stdin / stdout / stderr (``tests/recipe_zygote.py``, the
socket half of its protocol), passes on the stop signals it gets, and exits as the job
did (a job killed by a signal kills this process with the same signal). Where the zygote
cannot serve the job (no zygote, an environment read at import time that differs from
the zygote's, a script that is not a recipe) it becomes the real interpreter instead.

Runs with ``python -S``: the standard library only, a start of a few milliseconds.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys

SOCKET = "MMDDPG_TEST_ZYGOTE_SOCKET"
PYTHON = "MMDDPG_TEST_REAL_PYTHON"
#: signals a job handles (stop, Ctrl-C, Slurm's warning, a closed terminal): passed on
FORWARDED = (signal.SIGTERM, signal.SIGINT, signal.SIGUSR2, signal.SIGHUP)


def _as_interpreter() -> None:
    python = os.environ[PYTHON]
    os.execv(python, [python, *sys.argv[1:]])


def _lines(conn: socket.socket):
    buf = b""
    while True:
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            yield json.loads(line)
        chunk = conn.recv(65536)
        if not chunk:
            return
        buf += chunk


def main() -> None:
    path = os.environ.get(SOCKET)
    if not path or len(sys.argv) < 2:
        _as_interpreter()
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        conn.connect(path)
    except OSError:  # the zygote is gone (its worker ended) or never started
        _as_interpreter()
    req = {"script": os.path.abspath(sys.argv[1]), "args": sys.argv[2:], "cwd": os.getcwd(),
           "env": dict(os.environ)}
    socket.send_fds(conn, [json.dumps(req).encode() + b"\n"], [0, 1, 2])
    replies = _lines(conn)
    first = next(replies, None)
    if first is None or "pid" not in first:  # refused: not a job the zygote can fork
        conn.close()
        _as_interpreter()
    pid = first["pid"]
    for sig in FORWARDED:
        signal.signal(sig, lambda s, _f: os.kill(pid, s))
    end = next(replies, None)
    code = 1 if end is None else int(end["code"])
    if code < 0:  # killed by signal -code: end the same way, as the job's caller expects
        signal.signal(-code, signal.SIG_DFL)
        os.kill(os.getpid(), -code)
    sys.exit(code)


if __name__ == "__main__":
    main()
