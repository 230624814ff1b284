"""Shared fixtures: a real SQLite MLflow store per test and Hydra-composed configs."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("RL_WARNINGS", "0")


@pytest.fixture(autouse=True, scope="session")
def _attack_partial_dir(tmp_path_factory):
    """Finished attack bounds kept for a resume (run_evaluation.attack_results) go to a
    temporary directory, not the checkout's checkpoints/ (subprocesses inherit it)."""
    os.environ["MMDDPG_ATTACK_PARTIAL"] = str(tmp_path_factory.mktemp("attack_partial"))


@pytest.fixture(scope="session")
def _template_store(tmp_path_factory) -> Path:
    """An empty, fully migrated MLflow SQLite store, made once per session.

    Creating a store runs MLflow's schema migrations (several seconds); tests copy this file
    instead. Each copy is still a real, independent store.
    """
    from mlflow.tracking import MlflowClient

    path = tmp_path_factory.mktemp("template") / "mlflow.db"
    MlflowClient(tracking_uri=f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture
def new_store(_template_store):
    """``new_store(directory) -> uri`` of a fresh store in ``directory``."""

    def make(directory: Path) -> str:
        directory.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(_template_store, directory / "mlflow.db")
        return f"sqlite:///{directory / 'mlflow.db'}"

    return make


@pytest.fixture
def store(tmp_path, new_store) -> str:
    return new_store(tmp_path)


def tiny_overrides(tmp_path, uri, **extra) -> list[str]:
    """A small but real training budget writing into ``tmp_path``."""
    values = dict(total_steps=300, learning_starts=100, checkpoint_every=100, log_every=50,
                  batch_size=32, buffer_size=10_000, progress="log", torch_threads=1)
    values.update(extra)
    out = [f"{k}={v}" for k, v in values.items()]
    return out + [f"mlflow.tracking_uri={uri}", f"checkpoint_dir={tmp_path / 'ck'}"]


def compose(overrides: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from mmddpg_rl.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return hydra_compose("train", overrides=overrides)


def run_recipe(script: str, args: list[str], cwd: Path, timeout: float = 600, check=True,
               **popen):
    """Run a recipe exactly as a user would, from ``cwd``."""
    env = {**os.environ, "RL_WARNINGS": "0", "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / script), *args], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=timeout, **popen)
    if check and proc.returncode != 0:
        raise AssertionError(f"{script} {args} failed ({proc.returncode}):\n"
                             f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def signal_train(tmp_path, args: list[str], ready, sig: int = signal.SIGTERM, *,
                 script: Path | None = None, returncode: int | None = None) -> str:
    """Start ``recipes/train.py args`` (or ``script args``), send it a real ``sig`` once
    ``ready()`` holds, and check it stopped as it should (SIGTERM: exit 143, one line, no
    traceback; SIGKILL: killed by it; else exit ``returncode``); its stderr."""
    env = {**os.environ, "RL_WARNINGS": "0", "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.Popen([sys.executable, str(script or ROOT / "recipes" / "train.py"),
                             *args], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 900  # a loaded machine: a signal before ready() is no test
        while time.time() < deadline and proc.poll() is None and not ready():
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read()
        assert ready(), "the training process was not ready to signal within 900 s"
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL, stderr[-2000:]
        return stderr
    assert proc.returncode == (143 if returncode is None else returncode), stderr[-2000:]
    assert "Traceback" not in stderr and signal.Signals(sig).name in stderr
    return stderr


def only_run(uri: str):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert len(runs) == 1, [r.info.run_id for r in runs]
    return client, runs[0]
