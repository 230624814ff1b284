"""How a process that imported the library ends (mmddpg_rl/__init__.py): its last exit
handler freezes the garbage collector, so the interpreter's final collections skip the
millions of objects torch, TorchRL and MLflow made, while module teardown still runs."""

from __future__ import annotations

import subprocess
import sys


def _python(code: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_the_last_exit_handler_freezes_the_collector(tmp_path):
    proc = _python("import atexit, gc, mmddpg_rl\n"
                   "before = gc.get_freeze_count()\n"
                   "atexit._run_exitfuncs()\n"
                   "print(before, gc.get_freeze_count() > 0)", tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["0", "True"]


def test_what_exit_still_does_is_done(tmp_path):
    """Handlers registered after the import run, in order, before the freeze; a file left
    open is flushed by module teardown; the exit status is the process's own."""
    out = tmp_path / "left_open.txt"
    proc = _python("import atexit, gc, sys, mmddpg_rl\n"
                   "import torch  # what makes the collections long\n"
                   "atexit.register(lambda: print('handler', gc.get_freeze_count() == 0))\n"
                   f"f = open({str(out)!r}, 'w'); f.write('kept')\n"
                   "cycle = []; cycle.append(cycle)\n"
                   "sys.exit(3)", tmp_path)
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout.split() == ["handler", "True"]
    assert out.read_text() == "kept"
