"""Hydra multirun sweeps into one MLflow store: grouping, parallel jobs, cluster launchers."""

from __future__ import annotations

import pytest

from conftest import compose, run_recipe, tiny_overrides


def sweep_runs(uri):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    parents = [r for r in runs if r.data.tags.get("sweep_parent") == "true"]
    jobs = [r for r in runs if r.data.tags.get("sweep_parent") != "true"]
    return parents, jobs


TINY = dict(total_steps=120, learning_starts=100, checkpoint_every=100, log_every=50)


@pytest.mark.parametrize("launcher,seeds", [("joblib", "0,1"), ("basic", "0,1")])
def test_multirun_groups_jobs_under_one_sweep(tmp_path, store, launcher, seeds):
    args = ["-m", f"hydra/launcher={launcher}", f"seed={seeds}",
            *tiny_overrides(tmp_path, store, **TINY)]
    if launcher == "joblib":
        # two jobs, each a fresh interpreter of joblib's, writing one SQLite store at once
        args.append("hydra.launcher.n_jobs=2")
    run_recipe("train.py", args, cwd=tmp_path)
    parents, jobs = sweep_runs(store)
    n = len(seeds.split(","))
    assert len(parents) == 1 and len(jobs) == n
    parent = parents[0]
    assert {r.data.tags["seed"] for r in jobs} == set(seeds.split(","))
    for r in jobs:
        assert r.info.status == "FINISHED"
        assert r.data.tags["sweep"] == parent.data.tags["sweep"]
        assert r.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert "train/episode_cost" in r.data.metrics
    assert parent.info.status == "FINISHED"


def test_submitit_local_launcher_runs(tmp_path, store):
    run_recipe("train.py", ["-m", "hydra/launcher=submitit_local", "seed=5",
                            "hydra.launcher.timeout_min=10",
                            *tiny_overrides(tmp_path, store, **TINY)], cwd=tmp_path)
    parents, jobs = sweep_runs(store)
    assert len(parents) == 1 and len(jobs) == 1
    assert jobs[0].info.status == "FINISHED" and jobs[0].data.tags["seed"] == "5"


@pytest.mark.parametrize("launcher,target", [
    ("local_parallel", "JoblibLauncher"),
    ("slurm", "SlurmLauncher"),
    ("submitit_local", "LocalLauncher"),
    ("ray_cluster", "RayLauncher"),
])
def test_cluster_launcher_configs_compose(launcher, target):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from conftest import ROOT
    from mmddpg_rl.config_store import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = hydra_compose("train", overrides=[f"hydra/launcher={launcher}", "seed=1"],
                            return_hydra_config=True)
    assert cfg.hydra.launcher._target_.endswith(target)
    if launcher == "slurm":
        assert cfg.hydra.launcher.cpus_per_task == 2
    if launcher == "ray_cluster":
        assert cfg.hydra.launcher.ray.remote.num_cpus == 2


def test_sweep_callback_is_configured():
    cfg = compose([])
    assert cfg.mlflow.parent_run_id is None  # single runs are not nested
