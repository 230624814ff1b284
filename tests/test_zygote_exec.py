"""A study's jobs start with ``$MMDDPG_JOB_PYTHON`` (mmddpg_rl.study.job_python), and the
suite's launcher for them (tests/zygote_exec.py) behaves as the interpreter would: the
recipe's exit code, output and stop signals, forked from the worker's recipe zygote, and a
script the zygote must not fork run by the real interpreter."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from omegaconf import OmegaConf

from conftest import ROOT, tiny_overrides
from mmddpg_rl.config import StudyConfig
from mmddpg_rl.study import JOB_PYTHON, Job, command, job_python

needs_launcher = pytest.mark.skipif(os.environ.get("MMDDPG_TEST_FORK") == "0",
                                    reason="MMDDPG_TEST_FORK=0: no recipe zygote")


def test_a_study_job_starts_with_the_named_interpreter(monkeypatch):
    cfg = OmegaConf.structured(StudyConfig(algos=["ddpg"]))
    job = Job("reacher", "ddpg", 0, "train", None)
    monkeypatch.setenv(JOB_PYTHON, "/opt/wrapped/python")
    assert job_python() == "/opt/wrapped/python"
    assert command(job, cfg, "sqlite:///x.db", "parent")[:2] == [
        "/opt/wrapped/python", str(ROOT / "recipes" / "train.py")]
    monkeypatch.delenv(JOB_PYTHON)
    assert command(job, cfg, "sqlite:///x.db", "parent")[0] == sys.executable


@needs_launcher
def test_the_launcher_gives_the_recipes_exit_code_and_output(tmp_path):
    launcher = os.environ[JOB_PYTHON]
    proc = subprocess.run([launcher, str(ROOT / "recipes" / "train.py"), "algo.critic_lr=0"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "error: algo.critic_lr=0.0 is not allowed" in proc.stderr
    assert "Traceback" not in proc.stderr
    # not a recipe: the real interpreter runs it, as `python <script>` would
    script = tmp_path / "other.py"
    script.write_text("import sys\nprint('argv', sys.argv[1:])\nsys.exit(3)\n")
    proc = subprocess.run([launcher, str(script), "a", "b"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3 and proc.stdout == "argv ['a', 'b']\n", proc.stderr


@needs_launcher
def test_the_launcher_passes_a_stop_signal_to_its_job(tmp_path, store):
    launcher = os.environ[JOB_PYTHON]
    args = tiny_overrides(tmp_path, store, total_steps=100_000, checkpoint_every=200,
                          log_every=100)
    proc = subprocess.Popen([launcher, str(ROOT / "recipes" / "train.py"), *args],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.time() + 600
        while time.time() < deadline and proc.poll() is None \
                and not list((tmp_path / "ck").glob("*/step_000000200/meta.json")):
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, stderr[-2000:]  # the trainer's own exit, passed back
    assert "stopped by SIGTERM" in stderr and "resume=" in stderr
