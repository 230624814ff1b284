"""A real two-job sweep through the Ray launcher (``hydra/launcher=ray_cluster``) on a local
Ray instance, against the basic launcher: the same runs, the same metrics.

Ray is a test dependency (the test extra; the Makefile installs the launcher plugin without
its ``cloudpickle<3`` pin, since MLflow here has 3.x, which works), so ``make test`` and CI
launch through it. The test runs with the interpreter named by ``$RAY_PYTHON`` (one that can
import ray and this project), else this one; it skips only where ray is missing, i.e. an
environment set up without the test extra. Checked with ray 2.60.0 (2026-12-15) and 2.61.0
(2026-12-18), hydra-ray-launcher 1.2.2, cloudpickle 3.1.3, Python 3.11 (docs/design.md).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys

import pytest
from mlflow.tracking import MlflowClient

from conftest import ROOT, recipe_env, run_recipe, tiny_overrides

RAY_PYTHON = os.environ.get("RAY_PYTHON") or (
    sys.executable if importlib.util.find_spec("ray") else None)
pytestmark = [pytest.mark.skipif(RAY_PYTHON is None, reason="ray is not installed "
                                 "(set RAY_PYTHON to an interpreter that has it)"),
              pytest.mark.slow]  # a Ray instance started, two sweeps


def _sweep(tmp_path, new_store, launcher: list[str]) -> dict:
    uri = new_store(tmp_path)
    args = ["-m", *launcher, "algo=ddpg", "seed=0,1", f"hydra.sweep.dir={tmp_path / 'multirun'}",
            *tiny_overrides(tmp_path, uri, total_steps=100, learning_starts=50, log_every=50,
                            checkpoint_every=100, buffer_size=1000)]
    if launcher or RAY_PYTHON != sys.executable:
        proc = subprocess.run([RAY_PYTHON, str(ROOT / "recipes" / "train.py"), *args],
                              cwd=tmp_path, env=recipe_env(), capture_output=True, text=True,
                              timeout=600)
    else:  # the basic launcher in this interpreter: forked from the recipe zygote, imports done
        proc = run_recipe("train.py", args, cwd=tmp_path, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    client = MlflowClient(tracking_uri=uri)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    jobs = [r for r in runs if "seed" in r.data.tags]
    assert sorted(r.info.status for r in jobs) == ["FINISHED", "FINISHED"]
    assert all(r.data.tags.get("mlflow.parentRunId") for r in jobs)  # nested under the sweep
    return {r.data.tags["seed"]: {
        k: [(m.step, m.value) for m in client.get_metric_history(r.info.run_id, k)]
        for k in r.data.metrics if k != "train/steps_per_second"} for r in jobs}


def test_ray_launcher_runs_a_sweep_like_the_basic_launcher(tmp_path, new_store):
    ray = _sweep(tmp_path / "ray", new_store, ["hydra/launcher=ray_cluster"])
    basic = _sweep(tmp_path / "basic", new_store, [])
    assert ray == basic
