"""A published policy evaluated from the shell (issue 33): `recipes/evaluate.py
bundle=results/paper run=<env>/<algo>/seed<k>` plays the protocol's own episodes, so its
per-episode costs are the bundle's."""

from __future__ import annotations

import pandas as pd

from conftest import ROOT, run_recipe


def test_evaluate_a_published_policy_reproduces_its_bundled_episodes(tmp_path):
    out = tmp_path / "eval"
    proc = run_recipe("evaluate.py", ["bundle=results/paper", "run=reacher/ddpg/seed3",
                                      "protocols=[mismatch]", "episodes=2", "progress=false",
                                      f"output_dir={out}"], cwd=tmp_path)
    assert "local files only (a published policy)" in proc.stdout
    ours = pd.read_csv(out / "mismatch_episodes.csv")
    keys = ["gear_scale", "damping_scale", "episode"]
    bundled = pd.read_parquet(ROOT / "results/paper/runs/reacher/ddpg/seed3/"
                              "mismatch_episodes.parquet")
    both = ours.merge(bundled[bundled.episode < 2], on=keys, suffixes=("", "_bundle"))
    assert len(ours) == len(both) == 50  # 25 cells x 2 episodes, each found in the bundle
    assert (both.discounted_cost - both.discounted_cost_bundle).abs().max() < 1e-9


def test_a_published_run_is_named_env_algo_seed(tmp_path):
    proc = run_recipe("evaluate.py", ["bundle=results/paper", "run=reacher/ddpg"],
                      cwd=tmp_path, check=False)
    assert proc.returncode == 2 and "run='reacher/ddpg' is not allowed" in proc.stderr
    assert "Traceback" not in proc.stderr
