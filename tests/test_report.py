"""The study report from the MLflow store: a tiny real study, the recipe, the notebook."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient
from rliable import metrics as rly

from conftest import (ROOT, TinyStudy, built_once, compose, kept_unchanged, run_recipe,
                      tiny_overrides)
from mmddpg_rl import report
from mmddpg_rl.algorithms import paper_algorithms
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.files import sha256
from mmddpg_rl.trainer import train

REPS = 200


@pytest.fixture(scope="session")
def report_study(tiny_study, tmp_path_factory):
    """2 algos x reacher x 2 seeds, trained and evaluated for real, tagged study=tiny: a copy
    of the session's tiny study (conftest.py).

    Plus two runs that the study must leave out: a finished but unevaluated one in the same
    study, and an evaluated ddpg seed 0 of another study (newer, so it wins the duplicate
    (env, algo, seed) when every study is read). Made once per test run, then only read.
    """
    def build(tmp):
        copy = tiny_study.copy(tmp)

        def run(algo, seed, study, evaluate=True):
            return train(compose([f"algo={algo}", f"seed={seed}", f"+mlflow.tags.study={study}",
                                  f"evaluate_at_end={str(evaluate).lower()}", "eval_episodes=2",
                                  *tiny_overrides(tmp, copy.uri, total_steps=150,
                                                  learning_starts=100, progress="none")]))

        ids = [[algo, seed, rid] for (algo, seed), rid in copy.run_ids().items()]
        return json.dumps([ids, run("mmddpg", 2, "tiny", evaluate=False), run("ddpg", 0, "other")])

    tmp, out = built_once(tmp_path_factory, "report_study", build)
    ids, unevaluated, other = json.loads(out)
    with kept_unchanged(tmp, "the report's study"):
        yield (tmp, f"sqlite:///{tmp / 'mlflow.db'}", {(a, s): rid for a, s, rid in ids},
               unevaluated, other)


@pytest.fixture(scope="session")
def recipe_out(report_study, tmp_path_factory):
    """recipes/report.py on a copy of that study (the report is also logged to its store);
    ``(output directory, store URI, completed process)``."""
    src = report_study[0]

    def build(tmp):
        copy = TinyStudy(src, "", src / "bundle", "").copy(tmp)
        proc = run_recipe("report.py", ["study=tiny", f"mlflow.tracking_uri={copy.uri}",
                                        f"bootstrap_reps={REPS}", f"output_dir={tmp / 'out'}",
                                        f"cache_dir={tmp / 'cache'}"], cwd=tmp)
        return proc.stdout

    tmp, stdout = built_once(tmp_path_factory, "report_recipe", build)
    with kept_unchanged(tmp, "the report recipe's output"):
        yield tmp / "out", f"sqlite:///{tmp / 'mlflow.db'}", stdout


def eval_csv(uri, run_id, name, dst) -> pd.DataFrame:
    """An artifact read straight from MLflow, independently of mmddpg_rl.report."""
    local = MlflowClient(tracking_uri=uri).download_artifacts(run_id, f"eval/{name}", str(dst))
    return pd.read_csv(local)


def per_seed(report_study, algo, protocol, dst) -> list[pd.DataFrame]:
    _, uri, ids, *_ = report_study
    return [eval_csv(uri, ids[(algo, s)], f"{protocol}.csv", dst / f"{algo}{s}")
            for s in (0, 1)]


def test_load_study_finds_the_evaluated_runs(report_study, tmp_path):
    _, uri, ids, unevaluated, other = report_study
    study = report.load_study(uri, study="tiny", cache_dir=tmp_path)
    assert set(study.runs["run_id"]) == set(ids.values())
    assert unevaluated not in set(study.runs["run_id"]) and not study.notes
    assert study.envs == ["reacher"] and study.algos("reacher") == ["mmddpg", "ddpg"]
    assert sorted(study.runs["seed"]) == [0, 0, 1, 1]
    assert set(study.tables) == {("reacher", "disturbance"), ("reacher", "mismatch")}
    assert len(study.tables[("reacher", "disturbance")]) == 4 * 20
    assert len(study.tables[("reacher", "mismatch")]) == 4 * 25
    for _, r in study.runs.iterrows():  # the artifacts are cached per run
        assert (tmp_path / r["run_id"] / "eval" / "mismatch.csv").exists()
    # 150 steps of 50-step episodes: one curve point per episode end, per run
    steps = study.curves.groupby("run_id")["step"].apply(list)
    assert steps.to_dict() == {rid: [50, 100, 150] for rid in ids.values()}
    assert len(study.episodes("reacher", "mismatch")) == 4 * 25 * 2

    every = report.load_study(uri, cache_dir=tmp_path)  # no study filter
    assert other in set(every.runs["run_id"]) and ids[("ddpg", 0)] not in set(every.runs["run_id"])
    assert len(every.runs) == 4 and any(ids[("ddpg", 0)] in n for n in every.notes)


def test_nonexistent_study_or_experiment_is_a_clear_error(report_study, tmp_path):
    tmp, uri, *_ = report_study
    with pytest.raises(ConfigError, match="study='nope'.*tiny"):
        report.load_study(uri, study="nope")
    with pytest.raises(ConfigError, match="experiment='nowhere'"):
        report.load_study(uri, experiment="nowhere")
    proc = run_recipe("report.py", ["study=nope", f"mlflow.tracking_uri={uri}",
                                    f"output_dir={tmp_path}"], cwd=tmp_path, check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("error: ") and "nope" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_recipe_writes_every_figure_and_both_tables(recipe_out):
    out, uri, stdout = recipe_out
    assert f"report in {out / 'results.md'}" in stdout
    for stem in ("disturbance_reacher", "mismatch_reacher", "learning_reacher"):
        png, svg = out / f"{stem}.png", out / f"{stem}.svg"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
        assert "<svg" in svg.read_text()[:2000] and svg.stat().st_size > 20_000
    md = (out / "results.md").read_text()
    for needle in ("# Study report: tiny", "lower is better", "IQM [95% CI]",
                   "P(cost MMDDPG < cost baseline)", "| disturbance | MMDDPG | 2 |",
                   "![disturbance_reacher.png](disturbance_reacher.png)"):
        assert needle in md
    tidy = pd.read_csv(out / "results.csv")
    assert set(tidy["table"]) == {"across_seeds", "worst_case", "iqm",
                                  "probability_of_improvement", "learning_curve"}
    # the report files are also in MLflow, in the run tagged study_report=tiny
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("mmddpg_rl")
    (run,) = client.search_runs([exp.experiment_id], "tags.study_report = 'tiny'")
    arts = {a.path for a in client.list_artifacts(run.info.run_id, "report")}
    assert {"report/results.md", "report/results.csv", "report/mismatch_reacher.svg"} <= arts


def test_numbers_match_a_hand_computation_from_the_artifacts(recipe_out, report_study,
                                                             tmp_path):
    out, *_ = recipe_out
    tidy = pd.read_csv(out / "results.csv")
    md = (out / "results.md").read_text()

    # mean ± std across seeds of the per-seed means, one disturbance configuration
    seeds = per_seed(report_study, "mmddpg", "disturbance", tmp_path)
    pick = [s[(s["mean_magnitude"] == 2) & (s["std"] == 1)]["mean_cost"].item() for s in seeds]
    rows = tidy[(tidy["table"] == "across_seeds") & (tidy["algo"] == "mmddpg")
                & (tidy["protocol"] == "disturbance") & (tidy["mean_magnitude"] == 2)
                & (tidy["std"] == 1)].set_index("statistic")["value"]
    assert rows["mean_cost"] == pytest.approx(np.mean(pick), rel=1e-9)
    assert rows["std_cost"] == pytest.approx(np.std(pick, ddof=1), rel=1e-9)
    assert f"| m=2, σ=1 | {np.mean(pick):.2f} ± {np.std(pick, ddof=1):.2f} |" in md

    # worst case over the mismatch grid, for ddpg
    seeds = per_seed(report_study, "ddpg", "mismatch", tmp_path)
    m = np.stack([s["mean_cost"].to_numpy() for s in seeds])  # [seeds, configs]
    worst = tidy[(tidy["table"] == "worst_case") & (tidy["algo"] == "ddpg")
                 & (tidy["protocol"] == "mismatch")].set_index("statistic")
    j = m.mean(axis=0).argmax()
    assert worst.loc["worst_mean_cost", "value"] == pytest.approx(m.mean(axis=0)[j])
    assert worst.loc["worst_std_cost", "value"] == pytest.approx(m[:, j].std(ddof=1))
    expected = f"gear={seeds[0]['gear_scale'][j]:g}, damping={seeds[0]['damping_scale'][j]:g}"
    assert worst.loc["worst_mean_cost", "config_name"] == expected
    assert worst.loc["seed_worst_mean", "value"] == pytest.approx(m.max(axis=1).mean())
    assert worst.loc["seed_worst_std", "value"] == pytest.approx(m.max(axis=1).std(ddof=1))
    assert worst.loc["grid_mean", "value"] == pytest.approx(m.mean())


def test_iqm_and_probability_of_improvement(recipe_out, report_study, tmp_path):
    out, *_ = recipe_out
    tidy = pd.read_csv(out / "results.csv")
    for protocol in ("disturbance", "mismatch"):
        mats = {a: np.stack([s["mean_cost"].to_numpy()
                             for s in per_seed(report_study, a, protocol, tmp_path / protocol)])
                for a in ("mmddpg", "ddpg")}
        for algo, m in mats.items():
            (row,) = tidy[(tidy["table"] == "iqm") & (tidy["algo"] == algo)
                          & (tidy["protocol"] == protocol)].itertuples()
            assert row.value == pytest.approx(rly.aggregate_iqm(m))
            assert m.min() <= row.ci_low <= row.ci_high <= m.max()
            assert m.min() <= row.value <= m.max()
        (row,) = tidy[(tidy["table"] == "probability_of_improvement")
                      & (tidy["protocol"] == protocol)].itertuples()
        assert (row.algo, row.baseline) == ("mmddpg", "ddpg")
        # lower cost is better: rliable on negated costs, = P(cost_mmddpg < cost_ddpg)
        expected = rly.probability_of_improvement(-mats["mmddpg"], -mats["ddpg"])
        assert row.value == pytest.approx(expected)
        assert 0 <= row.ci_low <= row.ci_high <= 1 and 0 <= row.value <= 1
        pairs = (mats["mmddpg"][:, None, :] < mats["ddpg"][None, :, :]).mean(axis=(0, 1))
        assert row.value == pytest.approx(pairs.mean())  # costs are continuous: no ties


def test_vectorised_bootstrap_statistics_equal_rliable():
    rng = np.random.default_rng(3)
    x = rng.integers(0, 4, size=(5, 7)).astype(float)  # many ties
    y = rng.integers(0, 4, size=(3, 7)).astype(float)
    y[:, 0] = x[:3, 0]
    assert report.improvement(x, y) == pytest.approx(rly.probability_of_improvement(x, y))
    boot = report.resample_seeds(x, 50, rng)
    assert boot.shape == (50, 5, 7)
    for b in boot:  # every replicate is whole seeds (rows) of x: one draw for all columns
        assert all((x == row).all(axis=1).any() for row in b)
    batch = report.improvement(boot, report.resample_seeds(y, 50, rng))
    assert batch.shape == (50,) and ((0 <= batch) & (batch <= 1)).all()


def test_improvement_replicates_from_draw_counts_are_those_of_the_resampled_matrices():
    """``improvement_samples`` counts each replicate's draws instead of building the
    resampled matrices: the same draws and, to the bit, the same replicates (ties, NaN and
    unequal seed counts included), so the published intervals do not move."""
    rng = np.random.default_rng(11)
    for nx, ny, tasks in ((10, 10, 25), (5, 3, 1), (4, 7, 6)):
        x = rng.integers(0, 4, size=(nx, tasks)).astype(float)  # many ties
        y = rng.integers(0, 4, size=(ny, tasks)).astype(float)
        x[0, 0] = np.nan
        point, samples = report.improvement_samples(x, y, reps=600,
                                                    rng=np.random.default_rng(4))
        draws = np.random.default_rng(4)
        bx = report.resample_seeds(-x, 600, draws)
        by = report.resample_seeds(-y, 600, draws)
        expected = np.concatenate([report.improvement(bx[i:i + 250], by[i:i + 250])
                                   for i in range(0, 600, 250)])
        assert np.array_equal(samples, expected)
        np.testing.assert_equal(point, rly.probability_of_improvement(-x, -y))  # NaN: NaN


def test_identical_configurations_give_the_interval_of_one():
    """Seeds are resampled jointly across configurations: a grid of k identical copies of
    one configuration is one configuration, not k independent replicates."""
    rng = np.random.default_rng(5)
    x = rng.normal(10, 2, size=(8, 1))  # 8 seeds: the 25 % trim cuts whole seeds at any k
    y = rng.normal(11, 2, size=(6, 1))
    one = report.iqm_interval(x, reps=REPS, rng=np.random.default_rng(1))
    grid = report.iqm_interval(np.repeat(x, 20, axis=1), reps=REPS,
                               rng=np.random.default_rng(1))
    assert grid == pytest.approx(one, rel=1e-12)
    one = report.improvement_interval(x, y, reps=REPS, rng=np.random.default_rng(2))
    grid = report.improvement_interval(np.repeat(x, 20, axis=1), np.repeat(y, 20, axis=1),
                                       reps=REPS, rng=np.random.default_rng(2))
    assert grid == pytest.approx(one, rel=1e-12)
    assert grid[2] - grid[1] > 0.3  # 8 vs 6 noisy seeds: a wide interval, as for one config


def test_tables_are_deterministic_and_skip_missing_comparisons(report_study, tmp_path):
    _, uri, *_ = report_study
    study = report.load_study(uri, study="tiny", cache_dir=tmp_path / "c")
    a = report.compute_tables(study, reps=REPS, seed=7)
    b = report.compute_tables(study, reps=REPS, seed=7)
    pd.testing.assert_frame_equal(a.tidy(), b.tidy())
    with pytest.raises(ConfigError, match="bootstrap_reps"):
        report.compute_tables(study, reps=0)

    # a study with one algorithm and one seed: no MMDDPG, no std across seeds
    lone = report.load_study(uri, study="other", cache_dir=tmp_path / "c")
    files = report.write_report(lone, tmp_path / "lone", reps=REPS)
    assert {f.name for f in files} >= {"results.md", "results.csv", "mismatch_reacher.png"}
    md = (tmp_path / "lone" / "results.md").read_text()
    assert "Skipped: needs MMDDPG" in md
    t = report.compute_tables(lone, reps=REPS)
    assert t.improvement.empty and t.worst_case["seed_worst_std"].isna().all()


def test_notebook_executes_on_the_tiny_study(report_study, tmp_path, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    _, uri, *_ = report_study
    monkeypatch.setenv("MMDDPG_TRACKING_URI", uri)
    monkeypatch.setenv("MMDDPG_STUDY", "tiny")
    monkeypatch.setenv("MMDDPG_BOOTSTRAP_REPS", str(REPS))
    monkeypatch.setenv("MMDDPG_REPORT_DIR", str(tmp_path / "nb"))
    monkeypatch.setenv("RL_WARNINGS", "0")
    path = ROOT / "notebooks" / "study_report.ipynb"
    nb = nbformat.read(path, as_version=4)
    # committed with its outputs (tests/test_notebook_outputs.py); executing replaces them
    NotebookClient(nb, kernel_name="python3", timeout=120,
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert sum("image/png" in o.get("data", {}) for o in outputs) == 3
    text = "".join(str(o.get("data", {}).get("text/markdown", "")) for o in outputs)
    assert "P(cost MMDDPG < cost baseline)" in text
    assert (tmp_path / "nb" / "results.md").exists()


PAPER = tuple(a for a in report.ALGO_ORDER if a in paper_algorithms())


def synthetic_study(seeds=3, algos=PAPER, envs=("reacher", "pusher")):
    """A Study built in memory (no store): every env, protocol and algorithm of the paper."""
    from mmddpg_rl.evaluation import protocol_grid

    rng = np.random.default_rng(0)
    runs, tables, curves = [], {}, []
    for env in envs:
        for a, algo in enumerate(algos):
            for s in range(seeds):
                rid = f"{env}-{algo}-{s}"
                runs.append(dict(env=env, algo=algo, seed=s, run_id=rid, start_time=0,
                                 study="syn"))
                for protocol in ("disturbance", "mismatch"):
                    grid = pd.DataFrame(protocol_grid(env, protocol))
                    f = grid.assign(mean_cost=10 + a + rng.normal(size=len(grid)),
                                    std_cost=1.0, episodes=5)
                    f = report.check_grid(env, protocol, f, rid)
                    f = pd.concat([pd.DataFrame(dict(env=env, algo=algo, seed=s, run_id=rid),
                                                index=f.index), f], axis=1)
                    tables.setdefault((env, protocol), []).append(f)
                steps = np.arange(50, 5001, 50)
                curves.append(pd.DataFrame(dict(env=env, algo=algo, seed=s, run_id=rid,
                                                step=steps, value=rng.normal(size=len(steps)))))
    return report.Study(name="syn", tracking_uri="memory:", experiment="x",
                        runs=pd.DataFrame(runs),
                        tables={k: pd.concat(v, ignore_index=True) for k, v in tables.items()},
                        curves=pd.concat(curves, ignore_index=True),
                        metric=report.CURVE_METRIC, cache_dir=Path("."))


def test_full_study_layout_every_env_and_algorithm(tmp_path):
    study = synthetic_study()
    files = report.write_report(study, tmp_path, reps=REPS, curve_points=20)
    names = {f.name for f in files}
    for env in ("reacher", "pusher"):
        for stem in ("disturbance", "mismatch", "learning"):
            assert {f"{stem}_{env}.png", f"{stem}_{env}.svg"} <= names
    t = report.compute_tables(study, reps=REPS, curve_points=20)
    assert len(t.improvement) == 2 * 2 * 4  # env x protocol x baseline
    assert set(t.improvement["baseline"]) == {"ddpg", "rarl", "pr_ddpg", "nr_ddpg"}
    assert len(t.iqm) == 2 * 2 * 5
    assert (t.curves.groupby(["env", "algo"]).size() == 20).all()
    # the learning curve on a 20-point grid: each bin averages 5 episodes of every seed
    c = study.curves
    c = c[(c["env"] == "pusher") & (c["algo"] == "rarl") & (c["step"] <= 250)]
    first = t.curves[(t.curves["env"] == "pusher") & (t.curves["algo"] == "rarl")].iloc[0]
    per_seed = c.groupby("seed")["value"].mean()
    assert first["step"] == 150 and first["mean"] == pytest.approx(per_seed.mean())
    assert first["std"] == pytest.approx(per_seed.std(ddof=1))
    md = (tmp_path / "results.md").read_text()
    assert md.index("## reacher") < md.index("## pusher")
    assert "| σ=[2,2,1] |" in md and "NR-DDPG" in md
    # heatmaps of one env share one colour scale
    from matplotlib.image import AxesImage

    figs = report.make_figures(study, t)
    # every figure has a caption under it, and every axis says what it is, with units
    captions = report.render.figure_captions(study, t)
    assert set(captions) == set(figs) - {"attack_reacher", "attack_pusher"}
    for stem in figs:
        assert f"![{stem}.png]({stem}.png)\n\n*{captions[stem]}*" in md, stem
    assert "PR-DDPG's curve sits highest" in captions["learning_pusher"]
    assert figs["mismatch_pusher"].axes[0].get_xlabel() == "actuator gear scale (× nominal)"
    assert figs["mismatch_pusher"].axes[0].get_ylabel() == "arm joint damping scale (× nominal)"
    assert "σ = [x, y, z] (N)" in figs["disturbance_pusher"].axes[0].get_xlabel()
    # Reacher's grid has a no-force cell: drawn as the change from it, per seed
    ax = figs["disturbance_reacher"].axes[0]
    assert ax.get_ylabel() == "change of discounted cost from no force"
    assert "mean magnitude m (N), isotropic std σ (N)" in ax.get_xlabel()
    change = report.render.change_from_nominal(study, "reacher")
    m = report.score_matrix(study, "reacher", "disturbance", "ddpg")
    assert change["DDPG"]["mean_cost"].to_numpy() == pytest.approx((m - m[:, [0]]).mean(0))
    assert report.render.change_from_nominal(study, "pusher") is None  # no no-force cell
    ims = [c for ax in figs["mismatch_pusher"].axes for c in ax.get_children()
           if isinstance(c, AxesImage)]
    assert len(ims) == 5 and len({im.get_clim() for im in ims}) == 1
    sub = t.across_seeds[(t.across_seeds["env"] == "pusher")
                         & (t.across_seeds["protocol"] == "mismatch")]
    assert ims[0].get_clim() == pytest.approx((sub["mean_cost"].min(), sub["mean_cost"].max()))
    import matplotlib.pyplot as plt

    plt.close("all")


def test_report_cache_is_per_user_and_checked_against_the_store(report_study, tmp_path,
                                                                monkeypatch):
    _, uri, ids, *_ = report_study
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))  # this user's cache dir
    study = report.load_study(uri, study="tiny")
    assert study.cache_dir.is_relative_to(tmp_path / "xdg" / "mmddpg_rl")
    f = study.cache_dir / ids[("ddpg", 1)] / "eval" / "mismatch.csv"
    good = f.read_bytes()
    bad = good.replace(b"1", b"2", 1)  # same size, other numbers
    f.write_bytes(bad)
    t = report.load_study(uri, study="tiny").tables[("reacher", "mismatch")]
    assert f.read_bytes() == good  # its hash no longer matched: downloaded again
    # a copy that matches its sidecar but not the run's evaluation now (re-evaluated) too
    side = f.with_name(f.name + ".json")
    meta = json.loads(side.read_text())
    f.write_bytes(bad)
    side.write_text(json.dumps({**meta, "sha256": sha256(f), "stamp": 1.5}))
    again = report.load_study(uri, study="tiny").tables[("reacher", "mismatch")]
    assert f.read_bytes() == good
    pd.testing.assert_frame_equal(t, again)


def test_a_regenerated_figure_is_byte_identical(tmp_path):
    """plots.save writes no date and fixed SVG ids, so regenerating a bundle's figures from
    the same tables changes no file (checked on the elements that carried them: clip paths
    of filled areas, and the metadata)."""
    from mmddpg_rl import plots

    def figure():
        fig, ax = plots.plt.subplots()
        ax.fill_between([0, 1, 2], [0, 1, 0], [1, 2, 1], alpha=0.2)
        ax.plot([0, 1, 2], [1, 0, 1])
        return fig

    first, second = plots.save(figure(), tmp_path / "a"), plots.save(figure(), tmp_path / "b")
    for a, b in zip(first, second):
        assert Path(a).read_bytes() == Path(b).read_bytes(), b


def test_attack_figure_has_one_panel_per_bound_on_a_shared_cost_axis():
    """Five algorithms at three bounds in one row of 15 groups were unreadable: the report's
    attack figure puts each bound in its own panel, algorithms as groups, bars per condition,
    every panel on the same cost scale (and a bound an algorithm lacks stays empty)."""
    from types import SimpleNamespace

    from mmddpg_rl.plots import plt
    from mmddpg_rl.report.render import attack_figure

    rows = []
    for bound in (1.0, 5.0, 200.0):
        for k, algo in enumerate(("mmddpg", "ddpg")):
            if bound == 200.0 and algo == "ddpg":
                continue
            rows.append({"env": "reacher", "algo": algo, "bound": bound, "seeds": 10,
                         **{f"{c}_cost": 5.0 + k + (bound == 200.0) * (c == "attacker")
                            for c in ("nominal", "random", "attacker")},
                         **{f"{c}_cost_std": 0.1 for c in ("nominal", "random", "attacker")}})
    fig = attack_figure(SimpleNamespace(attack=pd.DataFrame(rows)), "reacher")
    axes = fig.axes
    assert [ax.get_title() for ax in axes] == [f"bound {b} N per axis" for b in (1, 5, 200)]
    assert {ax.get_xlabel() for ax in axes} == {"algorithm"}
    assert all([t.get_text() for t in ax.get_xticklabels()] == ["MMDDPG", "DDPG"]
               for ax in axes)
    assert len({ax.get_ylim() for ax in axes}) == 1  # shared cost axis
    heights = [[p.get_height() for p in ax.patches] for ax in axes]
    assert heights[0] == [5.0, 6.0, 5.0, 6.0, 5.0, 6.0]  # nominal, random, attacker bars
    assert heights[2][2] == 5.0 and np.isnan(heights[2][1])  # DDPG has no 200 N row
    assert heights[2][4] == 6.0  # MMDDPG's attacker bar at 200 N
    assert axes[0].get_ylabel() == "discounted cost (lower is better)"
    assert attack_figure(SimpleNamespace(attack=pd.DataFrame(rows)), "pusher") is None
    plt.close(fig)


def test_a_grid_flatter_than_the_seeds_spread_says_its_worst_configuration_is_noise():
    """Issue 32: Reacher's force grid moves costs by < 0.002 while seeds differ by far more;
    results.md says its "worst configuration" is noise instead of letting it read as a
    harder force."""
    study = synthetic_study(envs=("reacher",))
    t = study.tables[("reacher", "disturbance")]
    t["mean_cost"] = 10 + t["seed"] + 1e-4 * t["config"]  # seeds 1 apart, the grid 0.002
    tables = report.compute_tables(study, reps=REPS, curve_points=20)
    note = report.render.flat_grid_note(study, tables, "reacher", "disturbance")
    assert note.startswith("reacher disturbance: the grid moves each algorithm's across-seed "
                           "mean cost by at most 0.0019 (max − min over its 20 configurations)")
    assert "noise" in report.markdown(study, tables)
    assert report.render.flat_grid_note(study, tables, "reacher", "mismatch") is None
