"""Hydra multirun ↔ MLflow: one parent run per sweep, every job nested under it.

``SweepCallback.on_multirun_start`` runs once in the launching process before any job:
it creates the store and experiment (parallel jobs creating a fresh SQLite store race on
its schema migration) and a parent run, whose id it writes into the sweep directory. Each
job reads that file (the sweep directory is shared by every launcher, Slurm included) and
tags its run with ``sweep`` and ``mlflow.parentRunId``, so the UI nests and filters them.
"""

from __future__ import annotations

import json
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig

from .tracking import tracking_uri
from .tracking import ensure_experiment, retry

SWEEP_FILE = "mlflow_sweep.json"


def sweep_id(sweep_dir: str | Path) -> str:
    return Path(sweep_dir).name


class SweepCallback(Callback):
    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        uri = tracking_uri(config.mlflow.tracking_uri)
        exp_id = ensure_experiment(uri, config.mlflow.experiment)
        sweep_dir = Path(config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        client = MlflowClient(tracking_uri=uri)
        overrides = " ".join(config.hydra.overrides.task)
        run = retry(client.create_run, exp_id, run_name=f"sweep {sweep_id(sweep_dir)}",
                     tags={"sweep": sweep_id(sweep_dir), "sweep_parent": "true",
                           "sweep_overrides": overrides})
        (sweep_dir / SWEEP_FILE).write_text(json.dumps(
            {"parent_run_id": run.info.run_id, "tracking_uri": uri, "sweep": sweep_id(sweep_dir)}))

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        path = Path(config.hydra.sweep.dir) / SWEEP_FILE
        if path.exists():
            info = json.loads(path.read_text())
            client = MlflowClient(tracking_uri=info["tracking_uri"])
            retry(client.set_terminated, info["parent_run_id"], "FINISHED")


def job_tags() -> dict[str, str]:
    """Tags for the current Hydra job: its sweep and parent run, when it is a multirun job."""
    hc = HydraConfig.get()
    if hc.mode != RunMode.MULTIRUN:
        return {}
    tags = {"sweep": sweep_id(hc.sweep.dir), "sweep_job": str(hc.job.num)}
    path = Path(hc.sweep.dir) / SWEEP_FILE
    if path.exists():
        tags["mlflow.parentRunId"] = json.loads(path.read_text())["parent_run_id"]
    return tags
