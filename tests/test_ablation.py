"""The ablation runner (variants as studies), its results folder and its decision rule."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from mlflow.tracking import MlflowClient

from conftest import ROOT
from mmddpg_rl.ablation import run_ablation, validate_ablation
from mmddpg_rl.ablation_results import decide, diff_interval, export
from mmddpg_rl.config_store import register_configs
from mmddpg_rl.errors import ConfigError


def ablation_cfg(overrides):
    register_configs()
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return hydra_compose("ablation", overrides=overrides)


def test_default_ablation_is_the_issue_s_grid():
    cfg = ablation_cfg([])
    validate_ablation(cfg)
    assert (cfg.algorithm, list(cfg.envs), cfg.seeds, cfg.total_steps, cfg.learning_starts,
            cfg.eval_episodes) == ("mmddpg", ["reacher", "pusher"], 5, 30000, 5000, 100)
    eps = sorted(float(o.split("=")[1]) for v in cfg.variants.values() for o in v
                 if o.startswith("algo.eps=") and "algo.floor=0.0" in v)
    assert eps == [1e-6, 1e-3, 1e-1, 1.0]
    assert any("algo.floor=0.1" in v for v in cfg.variants.values())


@pytest.mark.parametrize("override,bad", [
    ("algorithm=nope", "nope"), ("envs=[mars]", "mars"), ("seeds=0", "0"),
    ("learning_starts=40000", "40000")])
def test_bad_ablation_config_is_refused(override, bad):
    with pytest.raises(ConfigError, match=bad):
        validate_ablation(ablation_cfg([override]))


def test_tiny_ablation_trains_exports_and_skips_what_is_done(tmp_path, store):
    cfg = ablation_cfg([
        "envs=[reacher]", "seeds=2", "total_steps=200", "learning_starts=100",
        "eval_episodes=2", "jobs=1", f"mlflow.tracking_uri={store}",
        f"output_dir={tmp_path / 'res'}", "~variants",
        '+variants={lit:["algo.eps=1e-6","log_every=100","checkpoint_every=100",'
        f'"checkpoint_dir={tmp_path / "ck"}"],'
        'floor:["algo.floor=0.1","log_every=100","checkpoint_every=100",'
        f'"checkpoint_dir={tmp_path / "ck"}"]}}'])
    assert run_ablation(cfg, tmp_path / "logs", export=lambda *_: export(cfg)) == []
    out = tmp_path / "res"
    runs = pd.read_csv(out / "runs.csv")
    assert sorted(zip(runs.variant, runs.seed)) == [("floor", 0), ("floor", 1), ("lit", 0),
                                                    ("lit", 1)]
    assert set(runs.floor) == {0.0, 0.1} and runs.nominal_cost.notna().all()
    assert runs.worst_user_grad_norm.gt(0).all()  # the gradient diagnostic was logged
    curves = pd.read_csv(out / "curves.csv.gz")
    assert {"train/user_grad_norm_max", "train/M2_nonpositive"} <= set(curves.metric)
    assert json.loads((out / "decision.json").read_text())["chosen"] in {"lit", "floor"}
    for name in ("summary.md", "curves.png", "curves.svg", "zero_action.csv"):
        assert (out / name).stat().st_size > 0
    # rerun: every run is in the store, nothing is trained again
    client = MlflowClient(tracking_uri=store)
    before = len(client.search_runs([client.get_experiment_by_name("mmddpg_rl").experiment_id]))
    assert run_ablation(cfg, tmp_path / "logs") == []
    after = len(client.search_runs([client.get_experiment_by_name("mmddpg_rl").experiment_id]))
    assert after == before


def _per_seed(nominal: dict, grid: dict) -> pd.DataFrame:
    return pd.DataFrame([dict(variant=v, seed=k, nominal=n, grid=g)
                         for v in nominal for k, (n, g) in enumerate(zip(nominal[v], grid[v]))])


def test_decision_takes_the_lowest_nominal_cost_when_the_grid_does_not_object():
    rng = np.random.default_rng(0)
    noise = lambda: 0.01 * rng.standard_normal(5)  # noqa: E731
    per_seed = _per_seed({"a": 0.7 + noise(), "b": 0.9 + noise()},
                         {"a": 0.8 + noise(), "b": 0.8 + noise()})
    assert decide(per_seed)[0] == "a"


def test_decision_passes_over_a_variant_clearly_worse_on_the_grid():
    rng = np.random.default_rng(1)
    noise = lambda: 0.01 * rng.standard_normal(5)  # noqa: E731
    per_seed = _per_seed({"a": 0.7 + noise(), "b": 0.72 + noise(), "c": 0.9 + noise()},
                         {"a": 1.5 + noise(), "b": 0.8 + noise(), "c": 0.8 + noise()})
    choice, reasons = decide(per_seed)
    assert choice == "b" and any("a is beaten" in r for r in reasons)


def test_difference_interval_covers_zero_for_identical_samples_only():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    d, lo, hi = diff_interval(x, x.copy())
    assert d == 0 and lo < 0 < hi
    d, lo, hi = diff_interval(x + 10, x)
    assert d == 10 and lo > 0


def test_the_published_figure_redraws_with_its_variants_named(tmp_path):
    """results/ablations/mmddpg_eps's figure comes from its own files: one legend naming
    each variant by its ε and floor, a title; the same files give the same bytes."""
    import shutil

    from mmddpg_rl.ablation_results import redraw_figure, variant_labels

    src = ROOT / "results" / "ablations" / "mmddpg_eps"
    labels = variant_labels(pd.read_csv(src / "runs.csv"))
    assert labels == {"eps1": "ε = 1, no floor", "eps1e-1": "ε = 0.1, no floor",
                      "eps1e-3": "ε = 0.001, no floor", "eps1e-6": "ε = 1e-06, no floor",
                      "floor0.1": "ε = 1e-06, floor ρ = 0.1"}
    folder = tmp_path / "mmddpg_eps"
    shutil.copytree(src, folder)
    redraw_figure(folder)
    svg = (folder / "curves.svg").read_text()
    assert "ε = 1e-06, floor ρ = 0.1" in svg and "ablation mmddpg_eps" in svg
    assert (folder / "curves.svg").read_bytes() == (src / "curves.svg").read_bytes()
