"""Results bundles on a tiny real study: the study's export hook, export → import → report
round trip, a published policy evaluated again, a study resumed from a bundle."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pandas as pd
import pytest
import torch
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from conftest import (STUDY_TIMEOUT, built_once, kept_unchanged, run_recipe, study_args,
                      study_config, study_runs)
from mmddpg_rl import bundle as bd
from mmddpg_rl import report
from mmddpg_rl.envs import task_spec
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation.attack_family import WORST, family_conditions

REPS = 100
RUNS = {f"reacher/{a}/seed{s}" for a in ("ddpg", "mmddpg") for s in (0, 1)}

@pytest.fixture
def published(tiny_study):
    """reacher × {ddpg, mmddpg} × 2 seeds, trained by the study recipe with a bundle: the
    session's tiny study (conftest.py), which these tests only read."""
    return tiny_study.root, tiny_study.uri, tiny_study.bundle, tiny_study.out


def report_body(md: str) -> list[str]:
    """results.md but what says where its runs were read: the line naming the source, and
    the versions section a bundle's report has (what its run.json files record)."""
    out, skipping = [], False
    for ln in md.splitlines():
        if ln.startswith("## "):
            skipping = ln == "## Versions"
        if not skipping and "study tag `tiny`" not in ln:
            out.append(ln)
    return out


def machine_paths(value, where="") -> list[str]:
    """Where in a JSON value an absolute path of this machine appears."""
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in machine_paths(v, f"{where}.{k}")]
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in machine_paths(v, f"{where}[{i}]")]
    return [f"{where}={value}"] if isinstance(value, str) and any(
        m in value for m in ("/tmp/", "/work/", "/home/", "/root/", "sqlite:///")) else []


def names(runs) -> set[str]:
    return {f"{r['env']}/{r['algo']}/seed{r['seed']}" for r in runs}


def test_study_exports_each_finished_batch(published):
    tmp, uri, root, out = published
    assert "exported reacher/ddpg to" in out and "exported reacher/mmddpg to" in out
    manifest = bd.read_manifest(root)
    assert manifest["format"] == bd.FORMAT and manifest["study"] == "tiny"
    assert manifest["written_with"]["torch"] == torch.__version__
    assert "/tmp/" not in (root / "manifest.json").read_text()
    assert names(manifest["runs"]) == RUNS
    for r in bd.read_runs(root):
        d = bd.run_dir(root, r["env"], r["algo"], r["seed"])
        from mmddpg_rl.evaluation import PAPER_PROTOCOLS  # a study's default protocols

        assert {p.name for p in d.iterdir()} == {
            "run.json", "metrics.parquet", "user_actor.pt", bd.CALIBRATION,
            *(f"{p}{s}.parquet" for p in PAPER_PROTOCOLS for s in ("", "_episodes"))}
        # the run recorded the code that trained it (tag git_commit), not the exporter's
        assert len(r["commit"]) == 40 and r["commit_source"] == "tag git_commit"
        # what exported it (versions, CPU, command), and no path of this machine
        assert {"python", "torch", "torchrl", "tensordict", "gymnasium", "mujoco", "numpy",
                "cpu", "command"} <= set(r["exported_with"])
        # ... and the install that trained it (its tag versions), which the report prints
        assert r["versions"]["torch"] == torch.__version__ and "cpu" in r["versions"]
        assert json.loads(r["tags"]["versions"]) == r["versions"]
        assert machine_paths(json.loads((d / "run.json").read_text())) == []
        assert r["tags"]["evaluated"] == "true" and r["params"]["total_steps"] == "150"
        m = pd.read_parquet(d / "metrics.parquet")
        assert m.loc[m["key"] == report.CURVE_METRIC, "step"].tolist() == [50, 100, 150]
        if r["algo"] == "mmddpg":  # the adversary's diagnostics travel with the run
            assert {"train/adversary_norm", "train/adversary_saturation", "train/M1",
                    "train/M2"} <= set(m["key"])
        state = torch.load(d / "user_actor.pt", weights_only=True)
        assert all(isinstance(v, torch.Tensor) for v in state.values())
        assert len(pd.read_parquet(d / "mismatch_episodes.parquet")) == 25 * 2


def test_export_is_idempotent_and_additive(published, tmp_path):
    _, uri, root, _ = published
    args = ["export", "study=tiny", f"bundle={tmp_path / 'b'}", f"mlflow.tracking_uri={uri}",
            f"cache_dir={tmp_path / 'cache'}"]
    out = run_recipe("bundle.py", args + ["algos=[ddpg]"], cwd=tmp_path).stdout
    assert "2 runs exported, 0 unchanged, 2 in all" in out
    res = bd.export_study(tmp_path / "b", study="tiny", tracking_uri=uri, algos=["mmddpg"],
                          cache_dir=tmp_path / "cache")
    assert len(res.exported) == 2 and names(bd.read_runs(tmp_path / "b")) == RUNS
    before = {p: p.read_bytes() for p in (tmp_path / "b").rglob("*") if p.is_file()}
    res = bd.export_study(tmp_path / "b", study="tiny", tracking_uri=uri,
                          cache_dir=tmp_path / "cache")
    assert res.exported == [] and len(res.unchanged) == 4
    assert before == {p: p.read_bytes() for p in (tmp_path / "b").rglob("*") if p.is_file()}
    # pieces exported separately hold what the study's own hook exported
    assert (tmp_path / "b" / "manifest.json").read_text() == (root / "manifest.json").read_text()
    for r in bd.read_runs(root):
        for f in ("mismatch.parquet", "disturbance_episodes.parquet", "metrics.parquet"):
            a = pd.read_parquet(bd.run_dir(root, r["env"], r["algo"], r["seed"]) / f)
            b = pd.read_parquet(bd.run_dir(tmp_path / "b", r["env"], r["algo"], r["seed"]) / f)
            pd.testing.assert_frame_equal(a, b)
    with pytest.raises(ConfigError, match="study='other' is not allowed.*'tiny'"):
        bd.export_study(tmp_path / "b", study="other", tracking_uri=uri)


def test_report_from_bundle_and_imported_store_equals_store(published, tmp_path, new_store):
    tmp, uri, root, _ = published
    from_store = report.write_report(report.load_study(uri, study="tiny",
                                                       cache_dir=tmp_path / "c"),
                                     tmp_path / "store", reps=REPS)
    run_recipe("report.py", [f"bundle={root}", f"bootstrap_reps={REPS}",
                             f"output_dir={tmp_path / 'bundle'}"], cwd=tmp_path)
    fresh = new_store(tmp_path / "fresh")
    assert bd.import_bundle(root, tracking_uri=fresh)["imported"] == sorted(RUNS)
    assert bd.import_bundle(root, tracking_uri=fresh) == {"imported": [],
                                                          "skipped": sorted(RUNS)}
    # into the bundle's own experiment, never mixed with the store's own runs
    imported = report.load_study(fresh, experiment="bundle-tiny", study="tiny",
                                 cache_dir=tmp_path / "c2")
    report.write_report(imported, tmp_path / "imported", reps=REPS)

    def read(d, name):
        return (d / name).read_text()

    def body(md):  # all but where the runs were read
        return report_body(md)

    files = {f.name for f in from_store}
    for d in ("bundle", "imported"):
        assert {p.name for p in (tmp_path / d).iterdir()} == files
        assert read(tmp_path / d, "results.csv") == read(tmp_path / "store", "results.csv")
        assert body(read(tmp_path / d, "results.md")) == body(read(tmp_path / "store",
                                                                   "results.md"))
    assert "bundle `" in read(tmp_path / "bundle", "results.md")
    # the versions its runs were trained under (their run.json), not "not recorded"
    line = next(ln for ln in read(tmp_path / "bundle", "results.md").splitlines()
                if ln.startswith("- trained and evaluated under:"))
    assert f"torch {torch.__version__}" in line and "(4 runs)" in line, line

    # the imported runs: nested under the import's parent (FINISHED), every metric
    # history, artifacts; the params but the machine's paths (never published)
    client = MlflowClient(tracking_uri=fresh)
    exp = client.get_experiment_by_name("bundle-tiny")
    assert client.get_experiment_by_name("mmddpg_rl") is None
    (parent,) = client.search_runs([exp.experiment_id], "tags.bundle_import = 'true'")
    assert parent.info.status == "FINISHED"
    src = MlflowClient(tracking_uri=uri)
    for r in client.search_runs([exp.experiment_id], "tags.source_run_id != ''"):
        assert r.data.tags["mlflow.parentRunId"] == parent.info.run_id
        orig = src.get_run(r.data.tags["source_run_id"])
        public = {k: v for k, v in orig.data.params.items() if k not in bd.PRIVATE_KEYS}
        assert r.data.params == public and r.info.status == "FINISHED"
        assert "checkpoint_dir" in orig.data.params and "checkpoint_dir" not in r.data.tags
        assert r.info.start_time == orig.info.start_time
        for key in ("train/episode_discounted_cost", "train/loss_user"):
            assert ([(m.step, m.value) for m in client.get_metric_history(r.info.run_id, key)]
                    == [(m.step, m.value) for m in src.get_metric_history(orig.info.run_id,
                                                                          key)])
        arts = {a.path for a in client.list_artifacts(r.info.run_id, "eval")}
        assert {"eval/disturbance.csv", "eval/mismatch_episodes.csv"} <= arts


def test_export_onto_a_full_disk_fails_in_one_line_and_keeps_what_was_written(published,
                                                                            tmp_path):
    import subprocess

    _, uri, _, _ = published
    full = tmp_path / "full"
    full.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=500k", "tmpfs", str(full)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip()}): needs root")
    try:  # room for one run (its actor is 280 KB), not two
        proc = run_recipe("bundle.py", ["export", "study=tiny", f"bundle={full / 'b'}",
                                        f"mlflow.tracking_uri={uri}",
                                        f"cache_dir={tmp_path / 'cache'}"],
                          cwd=tmp_path, check=False)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
        (line,) = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
        assert "cannot write" in line and "No space left on device" in line
        assert "the runs exported before it are kept" in line
        left = [p.name for p in (full / "b").rglob(".*")]
        assert left == []  # no half-written run directory
        kept = list((full / "b").glob("runs/*/*/seed*"))
        assert len(kept) == 1 and {p.name for p in kept[0].iterdir()} >= {"run.json",
                                                                         "user_actor.pt"}
    finally:
        subprocess.run(["umount", "-l", str(full)], capture_output=True)


def test_published_actor_reproduces_its_evaluation(published):
    from mmddpg_rl.evaluation import evaluate

    _, _, root, _ = published
    actor, info = bd.load_user_actor(root, "reacher", "mmddpg", 1)
    assert info["seed"] == 1 and info["config"]["algo"]["name"] == "mmddpg"
    again = evaluate(actor, "reacher", "mismatch", episodes=2, progress=False)
    stored = pd.read_parquet(bd.run_dir(root, "reacher", "mmddpg", 1) / "mismatch.parquet")
    np.testing.assert_array_equal(again["mean_cost"].to_numpy(), stored["mean_cost"].to_numpy())
    with pytest.raises(ConfigError,
                       match="reacher/rarl/seed0"):
        bd.load_user_actor(root, "reacher", "rarl", 0)


def test_export_plays_spec6s_calibration_episodes_and_calibrate_replays_them(published,
                                                                           tmp_path):
    """Each exported run holds its actor's costs on SB3 DDPG's episodes (SPEC §6);
    ``bundle.py calibrate`` writes them for a bundle exported without: the same numbers."""
    from mmddpg_rl.evaluation import calibration_costs

    _, _, root, _ = published
    manifest = bd.read_manifest(root)
    assert all(e["calibration"] == bd.CALIBRATION for e in manifest["runs"])
    actor, _ = bd.load_user_actor(root, "reacher", "ddpg", 1)
    stored = pd.read_parquet(bd.run_dir(root, "reacher", "ddpg", 1) / bd.CALIBRATION)
    pd.testing.assert_frame_equal(stored, calibration_costs(actor, "reacher"))
    assert stored["reset_seed"].tolist() == list(range(10_000, 10_050))

    copy = tmp_path / "bundle"
    shutil.copytree(root, copy)
    for r in bd.read_runs(copy):
        (bd.run_dir(copy, r["env"], r["algo"], r["seed"]) / bd.CALIBRATION).unlink()
    bd.write_manifest(copy, manifest["study"])
    assert "calibration" not in bd.read_manifest(copy)["runs"][0]
    out = run_recipe("bundle.py", ["calibrate", f"bundle={copy}", "algos=[ddpg]"],
                     cwd=tmp_path).stdout
    assert "2 runs played on SPEC §6's reference episodes" in out, out
    pd.testing.assert_frame_equal(
        pd.read_parquet(bd.run_dir(copy, "reacher", "ddpg", 1) / bd.CALIBRATION), stored)
    assert [("calibration" in e) for e in bd.read_manifest(copy)["runs"]] == [
        True, True, False, False]  # ddpg seeds 0, 1; mmddpg untouched
    bad = run_recipe("bundle.py", ["calibrate", f"bundle={copy}", "algos=[td4]"],
                     cwd=tmp_path, check=False)
    assert bad.returncode == 2 and "algos=['td4']" in bad.stderr, bad.stderr


def test_study_resumed_from_a_bundle_skips_exactly_the_bundled_runs(published, tmp_path,
                                                                    new_store, capsys):
    from mmddpg_rl.study import run_study

    _, _, root, _ = published
    fresh = new_store(tmp_path / "fresh")  # another machine: an empty store, the bundle
    jobs = run_study(study_config(study_args(tmp_path, fresh, 3, bundle=str(root),
                                             dry_run="true")), tmp_path / "logs")
    out = capsys.readouterr().out
    assert "6 runs — 4 done, 0 evaluate, 0 resume, 2 train (4 of the done in bundle" in out
    assert {f"{j.env}/{j.algo}/seed{j.seed}" for j in jobs if j.in_bundle} == RUNS
    would = sorted(ln.strip() for ln in out.splitlines() if "would" in ln)
    assert would == ["would train: reacher/ddpg/seed2", "would train: reacher/mmddpg/seed2"]
    # the bundle's runs were trained with 150 steps: not a 200-step study's
    jobs = run_study(study_config(study_args(tmp_path, fresh, 2, bundle=str(root),
                                             dry_run="true", total_steps=200)),
                     tmp_path / "logs")
    assert [j.action for j in jobs] == ["train"] * 4
    with pytest.raises(ConfigError, match="study 'tiny'"):
        run_study(study_config(study_args(tmp_path, fresh, 2, bundle=str(root),
                                          dry_run="true", name="else")), tmp_path / "logs")
    manifest = json.loads((root / "manifest.json").read_text())
    assert len(manifest["runs"]) == 4  # a dry run exports nothing


# =========================================================================== the attack protocol
# These continue the published study with the attack protocol, so they change its store and
# bundle: on a copy of the session's tiny study, attacked once per test run.
ATTACK = ["protocols=[disturbance,mismatch,attack]", "attack.bounds=[1.0]", "attack.steps=150",
          "attack.learning_starts=100", "attack.batch_size=16", "attack.episodes=3",
          "attack.attacker_seeds=[0]"]
ATTACK_SETTINGS = ("bounds=1 steps=150 learning_starts=100 batch_size=16 hidden=128,128 "
                   "attacker_seeds=0 episodes=3; results ")
ATTACK_FILES = {"attack.parquet", "attack_episodes.parquet", "attack_training.parquet"}
#: the attacked study's tests: its attack takes minutes
ATTACKED = pytest.mark.slow


@pytest.fixture(scope="session")
def attacked(tiny_study, tmp_path_factory):
    """The published study run again with the attack protocol on: a dry run first (what it
    plans), then for real (what it does). On a copy of the session's tiny study, attacked
    once per test run (conftest.built_once) and then only read."""
    from mmddpg_rl.study import run_study

    def build(tmp):
        copy = tiny_study.copy(tmp)
        planned = run_study(study_config(study_args(tmp, copy.uri, 2, bundle=str(copy.bundle),
                                                    dry_run="true") + ATTACK), tmp / "logs")
        (tmp / "planned.pkl").write_bytes(pickle.dumps(planned))
        return run_recipe("study.py", study_args(tmp, copy.uri, 2, bundle=str(copy.bundle))
                          + ATTACK, cwd=tmp, timeout=STUDY_TIMEOUT).stdout

    tmp, out = built_once(tmp_path_factory, "attacked_study", build)
    planned = pickle.loads((tmp / "planned.pkl").read_bytes())
    with kept_unchanged(tmp, "the attacked study"):
        yield tmp, f"sqlite:///{tmp / 'mlflow.db'}", tmp / "bundle", planned, out


def dry_plan(tmp, uri, root, *extra):
    from mmddpg_rl.study import run_study

    return run_study(study_config(study_args(tmp, uri, 2, bundle=root, dry_run="true")
                                  + list(extra)), tmp / "logs")


@ATTACKED
def test_attack_study_attacks_only_what_is_missing(attacked):
    tmp, uri, root, planned, out = attacked
    # done for the paper's two protocols, without the attack: evaluate, on the attack alone
    assert [(j.action, j.protocols, j.in_bundle) for j in planned] == [
        ("evaluate", ("attack",), False)] * 4
    assert "4 runs — 0 done, 4 evaluate, 0 resume, 0 train" in out, out
    assert "exported reacher/ddpg to" in out and "exported reacher/mmddpg to" in out
    client, runs, _ = study_runs(uri)
    for r in runs:
        tags = r.data.tags
        from mmddpg_rl.evaluation import PAPER_PROTOCOLS as PROTOCOLS  # evaluated at the end

        assert tags["eval_protocols"] == ",".join(sorted({"attack", *PROTOCOLS}))
        assert tags["eval_episodes"] == "2" and tags["eval_attack"].startswith(ATTACK_SETTINGS)
        assert tags["attacked_together"] == tags["seed"]  # the study attacks each run alone
        assert r.data.metrics["eval/attack/b1/attacker_cost"] > 0
        # the paper's protocols were not evaluated again
        assert len(client.get_metric_history(r.info.run_id, "eval/mismatch/mean_cost")) == 1
    # now done, in the store and in the bundle; other attack settings are not this study's
    assert [j.action for j in dry_plan(tmp, uri, str(root), *ATTACK)] == ["done"] * 4
    again = dry_plan(tmp, uri, str(root), *ATTACK, "attack.episodes=4")
    assert [(j.action, j.protocols) for j in again] == [("evaluate", ("attack",))] * 4
    assert [j.action for j in dry_plan(tmp, uri, str(root))] == ["done"] * 4  # paper only


@ATTACKED
def test_bundle_holds_the_attack_tables(attacked, tmp_path):
    tmp, uri, root, _, _ = attacked
    client = MlflowClient(tracking_uri=uri)
    manifest = bd.read_manifest(root)
    for r, entry in zip(bd.read_runs(root), manifest["runs"]):
        d = bd.run_dir(root, r["env"], r["algo"], r["seed"])
        assert ATTACK_FILES <= {p.name for p in d.iterdir()}
        assert set(entry["attack"]["files"]) == ATTACK_FILES
        assert entry["attack"]["settings"] == r["tags"]["eval_attack"]
        assert r["eval_summary"]["attack"]["eval/attack/b1/attacker_cost"] > 0
        for stem in ("attack", "attack_episodes", "attack_training"):
            local = client.download_artifacts(r["run_id"], f"eval/{stem}.csv",
                                              str(tmp_path / r["run_id"]))
            pd.testing.assert_frame_equal(pd.read_parquet(d / f"{stem}.parquet"),
                                          report.read_table(local))
    assert "attack.parquet" in " ".join(manifest["layout"])


@ATTACKED
def test_the_family_is_added_to_a_bundle_attacked_before_it(attacked, tmp_path):
    """A bundle attacked before the state-feedback family existed (its attack tables hold
    nominal, random and attacker only) gets the family and the worst case played from its
    user actors by attack_family_bundle: the published rows keep their numbers and values,
    the worst case is at least the strongest attacker, a second call changes nothing."""
    from mmddpg_rl.evaluation.attack import CONDITIONS

    _, _, root, _, _ = attacked
    copy = tmp_path / "bundle"
    shutil.copytree(root, copy)
    d = bd.run_dir(copy, "reacher", "ddpg", 0)
    full = {stem: pd.read_parquet(d / f"{stem}.parquet") for stem in ("attack",
                                                                      "attack_episodes")}
    for stem, frame in full.items():  # as published before issue 32's family
        old = frame[frame["condition"].isin(CONDITIONS)].drop(
            columns=[c for c in ("worst_of",) if c in frame])
        old.reset_index(drop=True).to_parquet(d / f"{stem}.parquet")
    before = pd.read_parquet(d / "attack_episodes.parquet")
    res = bd.attack_family_bundle(copy, algos=["ddpg"])
    assert "reacher/ddpg/seed0" in res["updated"] and not res["skipped"]
    episodes = pd.read_parquet(d / "attack_episodes.parquet")
    family = family_conditions(task_spec("reacher"))
    assert set(episodes["condition"]) == {*CONDITIONS, *family, WORST}
    n = len(before)
    pd.testing.assert_frame_equal(episodes.iloc[:n][before.columns].reset_index(drop=True),
                                  before, check_dtype=False)  # published rows first, as they were
    table = pd.read_parquet(d / "attack.parquet").set_index("condition")
    assert table.loc[WORST, "mean"] >= table.loc[["attacker", *family], "mean"].max() - 1e-9
    # the same episodes played again: the tables come out as they are
    tables = {p.name: pd.read_parquet(p) for p in d.glob("attack*.parquet")}
    bd.attack_family_bundle(copy, algos=["ddpg"])
    for name, frame in tables.items():
        pd.testing.assert_frame_equal(pd.read_parquet(d / name), frame)


@ATTACKED
def test_more_attacker_seeds_join_a_bundled_attack(attacked, tmp_path, new_store):
    """attack_seeds_bundle trains attackers of new seeds at one bound against a batch as it
    was attacked, at the runs' own settings: their rows join the trained attacker (its mean
    is then over every seed), every published row keeps its values and the base rows their
    numbers, the worst case is taken again, and the study still finds the runs attacked."""
    from mmddpg_rl.evaluation.attack import CONDITIONS
    from mmddpg_rl.evaluation.attack import attack as attack_fn
    from mmddpg_rl.run_evaluation import attack_settings
    from mmddpg_rl.run_tags import attack_node

    _, _, root, _, _ = attacked
    copy = tmp_path / "bundle"
    shutil.copytree(root, copy)
    stems = ("attack", "attack_episodes", "attack_training")
    dirs = [bd.run_dir(copy, "reacher", "mmddpg", s) for s in (0, 1)]  # each attacked alone
    before = [{x: pd.read_parquet(d / f"{x}.parquet") for x in stems} for d in dirs]
    with pytest.raises(ConfigError, match=r"attacker_seeds=\[0\].*it has \[0\]"):
        bd.attack_seeds_bundle(copy, env="reacher", bound=1.0, attacker_seeds=[0],
                               algos=["mmddpg"])
    res = bd.attack_seeds_bundle(copy, env="reacher", bound=1.0, attacker_seeds=[3],
                                 algos=["mmddpg"])
    assert res == {"updated": ["reacher/mmddpg/seed0", "reacher/mmddpg/seed1"], "skipped": []}
    assert bd.attack_seeds_bundle(copy, env="reacher", bound=5.0, attacker_seeds=[3],
                                  algos=["ddpg"]) == {
        "updated": [], "skipped": ["reacher/ddpg/seed0", "reacher/ddpg/seed1"]}  # not at 5 N

    # what the new seed found is what an attack of the same batch with that seed finds
    node = attack_node(json.loads((dirs[0] / "run.json").read_text())["tags"]["eval_attack"])
    assert node["bounds"] == [1.0] and node["steps"] == 150  # the tag read back
    _, settings = attack_settings({**node, "bounds": None, "attacker_seeds": [3]}, 0)
    for k, (d, old) in enumerate(zip(dirs, before)):
        actor = bd.load_user_actor(copy, "reacher", "mmddpg", k)[0]
        alone = attack_fn("reacher", actor, bound=1.0, settings=settings).episodes
        e = pd.read_parquet(d / "attack_episodes.parquet")
        published = old["attack_episodes"]
        base = published["condition"].isin(CONDITIONS).to_numpy()
        n = int(base.sum())
        pd.testing.assert_frame_equal(e.iloc[:n], published[base].reset_index(drop=True))
        added = e.iloc[n:n + 3]
        assert set(added["condition"]) == {"attacker"} and set(added["attacker_seed"]) == {3}
        want = alone[alone.condition == "attacker"]["cost"].to_numpy()
        np.testing.assert_array_equal(added["cost"].to_numpy(), want)
        rest = e.iloc[n + 3:]
        kept = published[~base & (published["condition"] != WORST).to_numpy()]
        pd.testing.assert_frame_equal(rest[rest.condition != WORST].reset_index(drop=True),
                                      kept.reset_index(drop=True))
        table = pd.read_parquet(d / "attack.parquet").set_index("condition")
        trained = e[e.condition == "attacker"]
        assert table.loc["attacker", "mean"] == pytest.approx(trained["cost"].mean())
        family = family_conditions(task_spec("reacher"))
        per_seed = trained.groupby("attacker_seed")["cost"].mean()
        assert table.loc[WORST, "mean"] >= max(per_seed.max(),
                                               table.loc[list(family), "mean"].max()) - 1e-9
        t = pd.read_parquet(d / "attack_training.parquet")
        assert len(t) > len(old["attack_training"])
        assert sorted(t["instance"].unique()) == [0, 1]  # the new one after the batch's one
        info = json.loads((d / "run.json").read_text())
        assert info["seeds_in_bundle"]["attacker_seeds"] == [3]
        assert info["tags"]["eval_attack"].startswith(ATTACK_SETTINGS)
    fresh = new_store(tmp_path / "fresh")
    assert [(j.action, j.in_bundle) for j in dry_plan(tmp_path, fresh, str(copy), *ATTACK)] \
        == [("done", True)] * 4  # the study's settings, still current
    with pytest.raises(ConfigError, match="it has \\[0, 3\\]"):
        bd.attack_seeds_bundle(copy, env="reacher", bound=1.0, attacker_seeds=[3],
                               algos=["mmddpg"])


@ATTACKED
def test_bundled_runs_without_their_attack_are_attacked_in_the_bundle(attacked, tmp_path,
                                                                      new_store):
    tmp, _, root, _, _ = attacked
    copy = tmp_path / "bundle"
    shutil.copytree(root, copy)
    fresh = new_store(tmp_path / "fresh")  # another machine: the bundle, no store runs
    assert [(j.action, j.in_bundle) for j in dry_plan(tmp_path, fresh, str(copy), *ATTACK)] \
        == [("done", True)] * 4
    other = [*ATTACK, "attack.episodes=4"]
    planned = dry_plan(tmp_path, fresh, str(copy), *other)
    assert [(j.action, j.protocols, j.in_bundle) for j in planned] == [
        ("evaluate", ("attack",), True)] * 4  # attacked where they are, not trained again
    attack = OmegaConf.to_container(study_config(study_args(tmp_path, fresh, 2) + other).attack)
    res = bd.attack_bundle(copy, attack=attack, algos=["ddpg"], seeds=[0])
    assert res == {"attacked": ["reacher/ddpg/seed0"], "current": []}
    assert bd.attack_bundle(copy, attack=attack, algos=["ddpg"], seeds=[0]) == {
        "attacked": [], "current": ["reacher/ddpg/seed0"]}
    assert [j.action for j in dry_plan(tmp_path, fresh, str(copy), *other)] == [
        "done", "evaluate", "evaluate", "evaluate"]
    d = bd.run_dir(copy, "reacher", "ddpg", 0)
    episodes = pd.read_parquet(d / "attack_episodes.parquet")
    family = family_conditions(task_spec("reacher"))  # played beside the trained attacker
    assert set(episodes["condition"]) == {"nominal", "random", "attacker", *family, WORST}
    assert len(episodes) == 4 * (4 + len(family))  # attack.episodes=4 of each condition
    m = pd.read_parquet(d / "metrics.parquet")
    assert len(m[m["key"] == "eval/attack/b1/attacker_cost"]) == 2  # the store's, then this
    with pytest.raises(ConfigError, match="attack.steps=0"):
        bd.attack_bundle(copy, attack={"steps": 0})

    # an (env, algo)'s pending seeds are attacked as one batch, each run given its own part
    res = bd.attack_bundle(copy, attack=attack, algos=["mmddpg"])
    assert res == {"attacked": ["reacher/mmddpg/seed0", "reacher/mmddpg/seed1"], "current": []}
    assert [j.action for j in dry_plan(tmp_path, fresh, str(copy), *other)] == [
        "done", "evaluate", "done", "done"]
    runs = {(r["algo"], r["seed"]): r for r in bd.read_runs(copy)}
    assert runs["mmddpg", 1]["tags"]["attacked_together"] == "0,1"
    assert runs["ddpg", 0]["tags"]["attacked_together"] == "0"
    from mmddpg_rl.evaluation.attack import attack as attack_fn
    from mmddpg_rl.run_evaluation import attack_settings
    bounds, settings = attack_settings(attack, 0)
    alone = attack_fn("reacher", bd.load_user_actor(copy, "reacher", "mmddpg", 1)[0],
                      bound=bounds[0], settings=settings).summary()
    table = pd.read_parquet(bd.run_dir(copy, "reacher", "mmddpg", 1) / "attack.parquet")
    for condition in ("nominal", "random"):  # these do not depend on the attacker
        assert table.set_index("condition").loc[condition, "mean"] == pytest.approx(
            alone.set_index("condition").loc[condition, "mean"], rel=1e-6)


@ATTACKED
def test_report_and_claims_with_the_attack_from_bundle_store_and_import(attacked, tmp_path,
                                                                        new_store):
    from mmddpg_rl import claims

    tmp, uri, root, _, _ = attacked
    store = report.load_study(uri, study="tiny", cache_dir=tmp_path / "c")
    from_store = report.write_report(store, tmp_path / "store", reps=REPS)
    report.write_report(bd.load_bundle(root), tmp_path / "bundle", reps=REPS)
    fresh = new_store(tmp_path / "fresh")
    assert len(bd.import_bundle(root, tracking_uri=fresh)["imported"]) == 4
    imported = report.load_study(fresh, experiment="bundle-tiny", study="tiny",
                                 cache_dir=tmp_path / "c2")
    report.write_report(imported, tmp_path / "imported", reps=REPS)
    # the imported runs carry their attack: a study on that experiment finds them done
    assert [j.action for j in dry_plan(tmp_path, fresh, "null", *ATTACK,
                                       "mlflow.experiment=bundle-tiny")] == ["done"] * 4

    names = {f.name for f in from_store}
    assert {"attack_reacher.png", "attack_reacher.svg"} <= names
    for d in ("bundle", "imported"):
        assert {p.name for p in (tmp_path / d).iterdir()} == names
        assert (tmp_path / d / "results.csv").read_text() == \
            (tmp_path / "store" / "results.csv").read_text()
        assert report_body((tmp_path / d / "results.md").read_text()) == report_body(
            (tmp_path / "store" / "results.md").read_text())
    md = (tmp_path / "store" / "results.md").read_text()
    assert "### Trained attacker" in md and "| 1 N | MMDDPG | 2 |" in md
    assert "![attack_reacher.png](attack_reacher.png)" in md
    # the row's numbers: the mean over seeds of each run's own attack table, with its CI
    tidy = pd.read_csv(tmp_path / "store" / "results.csv")
    a = store.attack
    for algo in ("ddpg", "mmddpg"):
        rows = tidy[(tidy["table"] == "attack") & (tidy["algo"] == algo)].set_index("statistic")
        mine = a[(a["algo"] == algo) & (a["condition"] == "attacker")]
        assert len(mine) == 2 and (rows["bound"] == 1.0).all()
        for stat, col in (("attacker_cost", "mean"), ("attacker_rise", "rise")):
            assert rows.loc[stat, "value"] == pytest.approx(mine[col].mean(), rel=1e-12)
            assert mine[col].min() <= rows.loc[stat, "ci_low"] <= rows.loc[stat, "ci_high"] \
                <= mine[col].max()
            assert rows.loc[f"{stat}_std", "value"] == pytest.approx(mine[col].std(ddof=1))

    res = claims.check_claims(root, reps=REPS)
    (claim,) = [c for c in res.claims if c.key == "A reacher"]
    assert [s.text for s in claim.statements] == [  # judged on the worst case (issue 32)
        f"MMDDPG's cost rises less than DDPG's under {claims.ATTACK_UNDER['worst']} "
        "(reacher, bounds 1 N)"]
    assert claim.verdict == "not resolved at 2 seeds"  # fewer than claims.MIN_SEEDS
    assert "## A reacher: reacher, worst-case attacker: MMDDPG's cost rises least" \
        in claims.markdown(res)


def test_attacked_runs_are_played_again_as_the_batches_they_were_attacked_in():
    """The bundle's attack actions (the family, more attacker seeds) take each batch whole,
    in its attack order; a batch with a seed not selected is refused in one line."""
    from types import SimpleNamespace

    def run(seed, together):
        return SimpleNamespace(env="reacher", algo="ddpg", seed=seed,
                               info={"tags": {"attacked_together": together}})

    a, b, c = run(0, "0,1"), run(1, "0,1"), run(2, "2")
    assert bd._attacked_batches([c, b, a]) == [("reacher", "ddpg", "2", [c]),
                                               ("reacher", "ddpg", "0,1", [a, b])]
    with pytest.raises(ConfigError, match=r"runs/reacher/ddpg.*\(0,1; lacking \[1\]\)"):
        bd._attacked_batches([a, c])
