"""Our DDPG against SB3 DDPG at equal budgets (SPEC §6) on a tiny real study: trained with
a checkpoint at every budget, each played on SB3's episodes, reported from the store and
again from the CSV."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf
from scipy import stats

from conftest import run_recipe
from mmddpg_rl import calibration as cal
from mmddpg_rl.checkpoint import load_user_policy
from mmddpg_rl.config import CalibrationConfig
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation import calibration_costs


def tiny_args(tmp_path, store, *extra):
    train = ["learning_starts=50", "batch_size=32", "buffer_size=1000", "log_every=50",
             f"checkpoint_dir={tmp_path / 'ck'}"]
    return ["envs=[reacher]", "seeds=2", "budgets=[100,150]", "jobs=1",
            f"output_dir={tmp_path / 'out'}", f"mlflow.tracking_uri={store}",
            "train_overrides=[" + ",".join(f"'{a}'" for a in train) + "]", *extra]


@pytest.mark.slow  # a study of its own (a checkpoint at every budget), played and reported
def test_calibration_trains_plays_each_budget_and_reports(tmp_path, store):
    args = tiny_args(tmp_path, store)
    out = run_recipe("calibration.py", args, cwd=tmp_path, timeout=1800).stdout
    assert "2 runs — 0 done, 0 evaluate, 0 resume, 2 train" in out, out
    assert "4 checkpoints played on SB3's episodes, 0 already" in out, out
    table = pd.read_csv(tmp_path / "out" / "calibration.csv")
    assert table[["budget", "seed"]].to_numpy().tolist() == [[100, 0], [100, 1], [150, 0],
                                                              [150, 1]]
    for r in table.itertuples():  # each number: that checkpoint's actor on SB3's episodes
        actor, meta = load_user_policy(cal.checkpoint_at(tmp_path / "ck" / r.run_id, r.budget))
        assert meta["counters"]["step"] == r.budget
        assert r.discounted_cost == calibration_costs(actor, "reacher")["discounted_cost"].mean()
    md = (tmp_path / "out" / "calibration.md").read_text()
    assert "| reacher | 100 | 2 |" in md and "| reacher | 150 | 2 |" in md
    assert (tmp_path / "out" / "calibration_reacher.png").exists()

    again = run_recipe("calibration.py", args, cwd=tmp_path).stdout  # nothing twice
    assert "2 runs — 2 done" in again and "0 checkpoints played on SB3's episodes, 4 already" \
        in again, again
    csv = tmp_path / "out" / "calibration.csv"
    run_recipe("calibration.py", ["steps=[report]", f"from_csv={csv}",
                                  f"output_dir={tmp_path / 'csv'}"], cwd=tmp_path)
    for name in ("calibration.md", "calibration.csv", "calibration_reacher.svg"):
        assert (tmp_path / "csv" / name).read_bytes() == (tmp_path / "out" / name).read_bytes()

    missing = run_recipe("calibration.py", tiny_args(tmp_path, store, "steps=[evaluate]",
                                                     "budgets=[120]"), cwd=tmp_path,
                         check=False)
    assert missing.returncode == 2 and "budgets=120" in missing.stderr \
        and "[50, 100, 150]" in missing.stderr, missing.stderr


@pytest.mark.parametrize("extra, key", [("budgets=[100,0]", "budgets=[100, 0]"),
                                        ("seeds=1", "seeds=1"),
                                        ("steps=[plot]", "steps=['plot']"),
                                        ("envs=[ant]", "env='ant'"),
                                        ("from_csv=x.csv", "from_csv='x.csv'")])
def test_bad_input_is_named(extra, key):
    cfg = OmegaConf.merge(OmegaConf.structured(CalibrationConfig),
                          OmegaConf.from_dotlist([extra]))
    with pytest.raises(ConfigError, match=re.escape(key)):
        cal.check_config(cfg)


def test_bad_input_is_one_clear_line_before_any_work(tmp_path, store):
    bad = run_recipe("calibration.py", tiny_args(tmp_path, store, "budgets=[100,0]"),
                     cwd=tmp_path, check=False)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        "error: budgets=[100, 0] is not allowed: a list of env step counts > 0"], bad.stderr
    assert not (tmp_path / "ck").exists() and not (tmp_path / "out").exists()


def test_welch_interval_and_relations():
    d, lo, hi = cal.welch(4.7, 0.5, 5, 5.12, 0.48, 5)
    for bound in (lo, hi):  # at either end of the 95 % interval the Welch test has p = 0.05
        p = stats.ttest_ind_from_stats(4.7 - bound, 0.5, 5, 5.12, 0.48, 5, equal_var=False)
        assert p.pvalue == pytest.approx(0.05)
    assert d == pytest.approx(-0.42)
    table = pd.DataFrame({"env": "reacher",
                          "budget": np.repeat([10_000, 25_000, 50_000, 777], 5),
                          "seed": np.tile(range(5), 4),
                          "discounted_cost": np.concatenate([
                              6.2 + np.linspace(-0.4, 0.4, 5),  # SB3's: within
                              9.0 + np.linspace(-0.4, 0.4, 5),  # far above SB3's 5.01
                              3.0 + np.linspace(-0.4, 0.4, 5),  # far below SB3's 5.12
                              np.ones(5)])})  # a budget SB3 has no number for
    got = cal.compare(table).set_index("budget")
    assert got.loc[[10_000, 25_000, 50_000], "relation"].tolist() == [cal.WITHIN, cal.HIGHER,
                                                                      cal.LOWER]
    assert pd.isna(got.loc[777, "sb3_mean"])
    assert cal.SB3_DDPG["pusher"][50_000] == (28.8, 4.3)  # SPEC §6's table
