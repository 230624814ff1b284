"""Ctrl-C keeps the work (issue 33): a first SIGINT during training checkpoints at the end of
the episode, ends the run KILLED and prints one line with the command that resumes it; a
second one stops at once. Real processes, real signals, a real store."""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT, only_run, tiny_overrides
from mmddpg_rl.checkpoint import load_checkpoint
from mmddpg_rl.errors import Terminated


def _logged_steps(path) -> list[int]:
    return [int(s) for s in re.findall(r" step (\d+)/", path.read_text())]


def test_ctrl_c_checkpoints_and_the_printed_command_resumes(tmp_path, store):
    # no periodic checkpoint before the end: the only one can come from the Ctrl-C
    args = ["algo=mmddpg", *tiny_overrides(tmp_path, store, total_steps=100_000,
                                           checkpoint_every=100_000, log_every=50)]
    out = tmp_path / "stdout.txt"
    env = {**os.environ, "RL_WARNINGS": "0", "HYDRA_FULL_ERROR": "0"}
    with out.open("w") as stdout:
        proc = subprocess.Popen([sys.executable, str(ROOT / "recipes" / "train.py"), *args],
                                cwd=tmp_path, env=env, stdout=stdout, stderr=subprocess.PIPE,
                                text=True)
        try:
            deadline = time.time() + 900  # a loaded machine: never signal before it trains
            while time.time() < deadline and proc.poll() is None and \
                    max(_logged_steps(out), default=0) < 300:
                time.sleep(0.02)
            assert proc.poll() is None, proc.stderr.read()
            seen = max(_logged_steps(out))
            proc.send_signal(signal.SIGINT)
            _, stderr = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
    started = out.read_text()
    client, run = only_run(store)
    run_id = run.info.run_id
    assert run.info.status == "KILLED"
    # the start says what runs where
    assert f"run {run_id} (seed 0): checkpoints ck/{run_id}" in started
    assert f"#/experiments/{run.info.experiment_id}/runs/{run_id}" in started
    assert f"store: {store}" in started and "reacher/mmddpg seed 0 (new)" in started

    _, meta, _ = load_checkpoint(tmp_path / "ck" / run_id)
    stopped = meta["counters"]["step"]
    # taken at the end of the episode the signal came in (50 steps; the log line read
    # before the signal may be one interval of 50 behind)
    assert seen <= stopped <= seen + 100 and stopped % 50 == 0, (seen, stopped)
    lines = [ln for ln in stderr.splitlines() if "resume with:" in ln]
    assert len(lines) == 1 and f"stopped by SIGINT at env step {stopped}" in lines[0], stderr
    command = shlex.split(lines[0].split("resume with: ", 1)[1])
    assert command[-1] == f"resume=ck/{run_id}"

    proc = subprocess.run([*command, f"total_steps={stopped + 100}"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    client, run = only_run(store)
    assert run.info.run_id == run_id and run.info.status == "FINISHED"
    episodes = sorted(m.step for m in client.get_metric_history(run_id, "train/episode_cost"))
    assert episodes == list(range(50, stopped + 101, 50))  # continued where it stopped
    # the resumed attempt's Hydra folder is the run's own (env, algo, seed), not the defaults'
    assert len(list((tmp_path / "outputs" / "reacher" / "mmddpg" / "seed0").iterdir())) == 2
    assert not (tmp_path / "outputs" / "reacher" / "ddpg").exists()


def test_a_second_ctrl_c_stops_at_once_and_outside_the_loop_the_first_does(tmp_path):
    """The trainer's handler, with real SIGINTs to this process: in the loop the first asks
    for the episode-end checkpoint and raises nothing; the second raises at once, naming the
    checkpoint roots to resume from. Outside the loop (setup) the first raises."""
    from mmddpg_rl.trainer import _StopRequest

    stop = _StopRequest()
    stop.install()
    try:
        (tmp_path / "run" / "step_000000050").mkdir(parents=True)  # a checkpoint's folder
        stop.in_loop, stop.roots = True, [tmp_path / "run"]
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.signum == signal.SIGINT
        with pytest.raises(Terminated, match="second SIGINT") as second:
            os.kill(os.getpid(), signal.SIGINT)
        assert second.value.exit_code == 130 and second.value.resume == stop.roots
        stop.in_loop, stop.signum = False, None
        with pytest.raises(Terminated, match="stopped by signal SIGINT"):
            os.kill(os.getpid(), signal.SIGINT)
    finally:
        stop.uninstall()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
