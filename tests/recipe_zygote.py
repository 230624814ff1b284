"""A process that has imported the recipes' libraries once and forks a child per recipe run.

Starting ``python recipes/<x>.py`` costs the suite about 7 seconds of imports (torch,
tensordict, TorchRL, MLflow, Hydra, MuJoCo) before the recipe does anything, and the suite
runs about a hundred recipes. ``tests/conftest.run_recipe`` therefore asks this process,
started once per pytest worker in a clean interpreter (no pytest, no threads, no MLflow
store opened, no torch computation run: nothing a fork could inherit half-done), to fork:
the child is still a process of its own (own pid, cwd, environment, signals, exit status,
stdout and stderr), as ``subprocess.run`` gives, but starts with the imports done. What is
read at import time (thread counts, MuJoCo's OpenGL back end, TorchRL's warnings) is the
zygote's: ``conftest`` sends only requests whose environment agrees with it there, and
runs the others as plain subprocesses.

Protocol, one JSON line each way on stdin / stdout: a request ``{"script", "args", "cwd",
"env", "out", "err", "status"}`` is answered ``{"pid": <child>}``; when the child ends,
its return code (negative: killed by that signal, as ``subprocess`` says it) is written to
the file ``status``. The zygote ends when its stdin closes.

A study's jobs reach it through a Unix socket instead (``$MMDDPG_TEST_ZYGOTE_SOCKET``, from
``tests/zygote_exec.py``, which a study starts as its jobs' interpreter): one JSON line
``{"script", "args", "cwd", "env"}`` sent with the job's stdin / stdout / stderr file
descriptors, answered ``{"pid": <child>}`` and, when the child ends, ``{"code": <return
code>}`` on the same connection; or ``{"refused": <why>}`` for a job it must not fork (a
script that is not a recipe, one that runs in a process of its own, an environment read at
import time that is not the zygote's).
"""

from __future__ import annotations

import json
import os
import runpy
import select
import socket
import sys
import traceback

RECIPES = os.path.realpath(os.path.join(os.path.dirname(__file__), "..", "recipes"))


def _preload() -> None:
    import mmddpg_rl.plots  # noqa: F401  (first: matplotlib's Agg back end)
    import gymnasium  # noqa: F401
    import hydra  # noqa: F401
    import mlflow  # noqa: F401
    import mmddpg_rl.bundle  # noqa: F401
    import mmddpg_rl.calibration  # noqa: F401
    import mmddpg_rl.claims  # noqa: F401
    import mmddpg_rl.config_store  # noqa: F401
    import mmddpg_rl.report  # noqa: F401
    import mmddpg_rl.run_evaluation  # noqa: F401
    import mmddpg_rl.study  # noqa: F401
    import mmddpg_rl.trainer  # noqa: F401


def _child(req: dict, fds: list[int] | None = None) -> int:
    """Become ``python <script> <args>`` run from ``cwd`` with ``env``; its exit code, with
    which ``_leave`` ends the child. ``fds``: its stdin, stdout and stderr (a socket
    request's), else /dev/null and the request's ``out`` and ``err`` files."""
    try:
        os.chdir(req["cwd"])
        os.environ.clear()
        os.environ.update(req["env"])
        if fds is None:
            fds = [os.open(os.devnull, os.O_RDONLY),
                   os.open(req["out"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644),
                   os.open(req["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)]
        for fd, target in zip(fds, (0, 1, 2)):
            os.dup2(fd, target)
            os.close(fd)
        sys.stdin = open(0, closefd=False)
        sys.stdout = open(1, "w", buffering=1, closefd=False)
        sys.stderr = open(2, "w", buffering=1, closefd=False)
        script = req["script"]
        sys.argv = [script, *req["args"]]
        sys.path[0] = os.path.dirname(script)  # as `python <script>` puts it
        runpy.run_path(script, run_name="__main__")
        return 0
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            return exc.code or 0
        print(exc.code, file=sys.stderr)  # as the interpreter does for a non-int code
        return 1
    except BaseException:
        traceback.print_exc()
        return 1


def _leave(code: int) -> None:
    """End the child as the interpreter ends (Py_FinalizeEx's order: non-daemon threads
    joined, atexit handlers run, stdio flushed) but without its module teardown: the
    recipe's outcome is in its files, store and exit status by then. A plain exit would
    still spend ~0.5 s tearing torch, MLflow and the rest down (3-4 s before the library
    froze the collector at exit, mmddpg_rl/__init__.py), ~100 times a suite."""
    import atexit
    import threading

    threading._shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def _reap(statuses: dict[int, object]) -> None:
    """Report every child that ended: to its status file, or to its socket connection."""
    while statuses:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        where = statuses.pop(pid, None)
        if where is None:
            continue
        code = os.waitstatus_to_exitcode(status)
        if isinstance(where, socket.socket):
            try:
                where.sendall(json.dumps({"code": code}).encode() + b"\n")
            except OSError:
                pass  # the job's caller is gone
            where.close()
            continue
        with open(where + ".tmp", "w") as f:
            f.write(str(code))
        os.replace(where + ".tmp", where)


def _listener() -> socket.socket | None:
    path = os.environ.get("MMDDPG_TEST_ZYGOTE_SOCKET")
    if not path:
        return None
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        server.bind(path)  # a path too long for a socket (a deep $TMPDIR), say: no socket,
        server.listen(16)  # and zygote_exec.py runs every job as the real interpreter
    except OSError as exc:
        print(f"recipe zygote: no socket for study jobs at {path}: {exc}", file=sys.stderr)
        server.close()
        return None
    return server


def _fork(req: dict, sockets: list, fds: list[int] | None = None) -> int:
    """The child of either kind of request (``_child``), started; its pid. The child closes
    ``sockets`` (the zygote's: its listener, its callers' connections; other entries are
    ignored), so a job's caller waits on nobody's connection but its own."""
    sys.stdout.flush()
    pid = os.fork()
    if pid == 0:
        for sock in sockets:
            if isinstance(sock, socket.socket):
                sock.close()
        _leave(_child(req, fds))  # in the child only
    return pid


def _refusal(req: dict) -> str | None:
    """Why a socket request must not be forked here (None: it may)."""
    script = req["script"]
    if os.path.dirname(script) != RECIPES:
        return f"{script} is not a recipe"
    if os.path.basename(script) in os.environ.get("MMDDPG_ZYGOTE_OWN", "").split(","):
        return f"{os.path.basename(script)} runs in a process of its own"
    for key in filter(None, os.environ.get("MMDDPG_ZYGOTE_IMPORT_ENV", "").split(",")):
        if req["env"].get(key) != os.environ.get(key):
            return f"{key} differs from the zygote's"
    return None


def _accept(server: socket.socket, statuses: dict[int, object]) -> None:
    """One socket request: its job forked (or refused), its connection kept for the code."""
    conn, _ = server.accept()
    data, fds, _, _ = socket.recv_fds(conn, 1 << 20, 3)
    while not data.endswith(b"\n"):
        chunk = conn.recv(1 << 20)
        if not chunk:
            break
        data += chunk
    req = json.loads(data)
    req["script"] = os.path.realpath(req["script"])
    why = _refusal(req)
    if why is not None or len(fds) != 3:
        for fd in fds:
            os.close(fd)
        conn.sendall(json.dumps({"refused": why or "no stdio"}).encode() + b"\n")
        conn.close()
        return
    pid = _fork(req, [server, conn, *statuses.values()], fds)
    statuses[pid] = conn
    for fd in fds:
        os.close(fd)
    conn.sendall(json.dumps({"pid": pid}).encode() + b"\n")


def main() -> None:
    _preload()
    statuses: dict[int, object] = {}
    server = _listener()
    sys.stdout.write(json.dumps({"ready": os.getpid()}) + "\n")
    sys.stdout.flush()
    while True:
        ready, _, _ = select.select([sys.stdin] + ([server] if server else []), [], [], 0.05)
        _reap(statuses)
        if server is not None and server in ready:
            _accept(server, statuses)
        if sys.stdin not in ready:
            continue
        line = sys.stdin.readline()
        if not line:
            break  # the worker is gone
        req = json.loads(line)
        pid = _fork(req, [server, *statuses.values()])
        statuses[pid] = req["status"]
        sys.stdout.write(json.dumps({"pid": pid}) + "\n")
        sys.stdout.flush()
    if server is not None:
        server.close()
    while statuses:  # children still running when the worker left: reap, do not orphan
        _reap(statuses)
        select.select([], [], [], 0.05)


if __name__ == "__main__":
    main()
