"""A results bundle is input from strangers, and one process owns a run (issue 35).

Every fault is made for real on real files: copies of published runs (``results/paper``)
with symbolic links, ``/dev/zero``, sparse oversized files, truncated and NaN tables,
misnamed and duplicated run directories; a full disk is a real tmpfs of a few hundred
kilobytes (``mount -t tmpfs``: root only, so those tests skip elsewhere); the lock is
tested with two real training processes. Errors are checked through the recipes a user
runs (one line on stderr, exit 2, no traceback) and the store is read back afterwards.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

from conftest import ROOT, recipe_env, run_recipe, tiny_overrides
from mmddpg_rl import bundle as bd
from mmddpg_rl.bundle_format import MAX_JSON, BadBundle, scan_runs
from mmddpg_rl.errors import ConfigError

PAPER = ROOT / "results" / "paper"
RUNS = (("reacher", "ddpg", 0), ("reacher", "ddpg", 1))


def copy_bundle(dst: Path, runs=RUNS) -> Path:
    """A bundle of published runs: the manifest and their directories, byte for byte."""
    dst.mkdir(parents=True)
    shutil.copy(PAPER / "manifest.json", dst)
    for env, algo, seed in runs:
        shutil.copytree(PAPER / "runs" / env / algo / f"seed{seed}",
                        dst / "runs" / env / algo / f"seed{seed}")
    return dst


@pytest.fixture
def bundle(tmp_path) -> Path:
    return copy_bundle(tmp_path / "b")


def seed_dir(root: Path, seed: int, algo: str = "ddpg") -> Path:
    return root / "runs" / "reacher" / algo / f"seed{seed}"


def refused(proc, *fragments: str) -> str:
    """The recipe failed in one line (exit 2, no traceback) saying ``fragments``."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, proc.stderr[-3000:]
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


def all_runs(uri: str) -> list:
    client = MlflowClient(tracking_uri=uri)
    ids = [e.experiment_id for e in client.search_experiments()]
    return client.search_runs(ids, run_view_type=3) if ids else []  # active and deleted


def edit_json(path: Path, **changes) -> None:
    info = json.loads(path.read_text())
    info.update(changes)
    path.write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")


# ------------------------------------------------------------------ a clean copy reads
def test_a_clean_copy_reads_as_published(bundle):
    study = bd.load_bundle(bundle)
    assert sorted(study.runs["seed"]) == [0, 1] and study.name == "paper"
    actor, info = bd.load_user_actor(bundle, "reacher", "ddpg", 1)
    assert info["seed"] == 1 and sum(p.numel() for p in actor.parameters()) > 0
    assert len(study.episodes("reacher", "disturbance")) > 0


# ------------------------------------------------------------------ links and paths
def test_a_symlinked_file_is_refused_by_import_and_report(bundle, tmp_path, new_store):
    secret = tmp_path / "id_rsa"
    secret.write_text("-----BEGIN OPENSSH PRIVATE KEY-----\n")
    actor = seed_dir(bundle, 0) / "user_actor.pt"
    actor.unlink()
    actor.symlink_to(secret)
    uri = new_store(tmp_path / "store")
    proc = run_recipe("bundle.py", ["import", f"bundle={bundle}", f"mlflow.tracking_uri={uri}"],
                      cwd=tmp_path, check=False)
    refused(proc, "seed0/user_actor.pt refused: a symbolic link")
    assert all_runs(uri) == []  # nothing imported, nothing left RUNNING
    proc = run_recipe("report.py", [f"bundle={bundle}", f"output_dir={tmp_path / 'out'}"],
                      cwd=tmp_path, check=False)
    refused(proc, "user_actor.pt refused: a symbolic link")
    with pytest.raises(BadBundle, match="symbolic link"):
        bd.load_user_actor(bundle, "reacher", "ddpg", 0)


def test_the_sb3_reference_is_read_as_a_bundle_file_by_the_claims(bundle, tmp_path):
    """The claims check reads a bundle's own SB3 reference (``sb3_reference.csv``): a link
    there is refused as any bundle file is, a header alone is no reference."""
    from mmddpg_rl.claims import check_claims
    from mmddpg_rl.sb3_reference import COLUMNS, CSV

    (bundle / CSV).write_text(",".join(COLUMNS) + "\n")
    assert not any(r.get("same_budget") for r in check_claims(bundle, reps=50).nominal)
    (bundle / CSV).unlink()
    (bundle / CSV).symlink_to("/dev/zero")
    with pytest.raises(BadBundle, match="sb3_reference.csv refused: a symbolic link"):
        check_claims(bundle, reps=50)


def test_a_symlinked_run_directory_is_refused(bundle, tmp_path):
    outside = tmp_path / "elsewhere"
    shutil.move(seed_dir(bundle, 1), outside)
    seed_dir(bundle, 1).symlink_to(outside, target_is_directory=True)
    with pytest.raises(BadBundle, match=r"seed1 refused: a symbolic link"):
        bd.load_bundle(bundle)


def test_the_layout_decides_env_algo_and_seed(bundle, tmp_path):
    path = seed_dir(bundle, 0) / "run.json"
    original = path.read_text()
    edit_json(path, env="../../../outside")
    proc = run_recipe("bundle.py", ["calibrate", f"bundle={bundle}"], cwd=tmp_path, check=False)
    refused(proc, "run.json refused: it says env='../../../outside'",
            "its directory runs/reacher/ddpg/seed0")
    assert not (tmp_path / "outside").exists() and not (bundle.parent / "outside").exists()
    path.write_text(original)
    edit_json(path, seed=0.7)
    with pytest.raises(BadBundle, match=r"seed=0.7 is not an integer"):
        bd.read_runs(bundle)
    path.write_text(original)
    edit_json(path, seed=1)
    with pytest.raises(BadBundle, match="it says env='reacher' algo='ddpg' seed=1"):
        bd.read_runs(bundle)
    path.write_text(original)
    assert [r["seed"] for r in bd.read_runs(bundle)] == [0, 1]


@pytest.mark.parametrize("name", ["seed0.bak", "seed0copy", "seed00", "notes"])
def test_a_directory_not_named_seed_k_is_an_error(bundle, name):
    shutil.copytree(seed_dir(bundle, 0), seed_dir(bundle, 0).with_name(name))
    with pytest.raises(BadBundle, match=f"{name} refused: not a run directory"):
        bd.load_bundle(bundle)


def test_a_duplicate_run_is_an_error(bundle):
    dup = seed_dir(bundle, 0).with_name("seed2")
    shutil.copytree(seed_dir(bundle, 0), dup)
    edit_json(dup / "run.json", seed=2)  # the same run under another seed's name
    with pytest.raises(BadBundle, match="is also the run of runs/reacher/ddpg/seed0"):
        bd.load_bundle(bundle)


def test_stray_files_are_refused(bundle):
    extra = seed_dir(bundle, 0) / "notes.txt"
    extra.write_text("x")
    with pytest.raises(BadBundle, match="notes.txt refused: not a file of a bundle's run"):
        bd.read_runs(bundle)
    extra.unlink()
    fifo = seed_dir(bundle, 0) / "metrics.parquet"
    fifo.unlink()
    os.mkfifo(fifo)
    with pytest.raises(BadBundle, match="metrics.parquet refused: not a regular file"):
        bd.read_runs(bundle)


# ------------------------------------------------------------------ JSON
def test_dev_zero_oversized_and_invalid_json_are_refused_in_one_line(bundle, tmp_path):
    manifest = bundle / "manifest.json"
    original = manifest.read_text()
    manifest.unlink()
    manifest.symlink_to("/dev/zero")
    proc = run_recipe("claims.py", [f"bundle={bundle}", f"output={tmp_path / 'C.md'}"],
                      cwd=tmp_path, check=False, timeout=120)
    refused(proc, "manifest.json refused: a symbolic link")
    manifest.unlink()
    manifest.write_text("")
    with pytest.raises(BadBundle, match="manifest.json refused: not valid JSON"):
        bd.read_manifest(bundle)
    manifest.write_text("[]")
    with pytest.raises(BadBundle, match="a list, not a bundle manifest"):
        bd.read_manifest(bundle)
    manifest.write_text(original)
    run = seed_dir(bundle, 1) / "run.json"
    keep = run.read_bytes()
    run.unlink()
    run.symlink_to("/dev/zero")
    with pytest.raises(BadBundle, match="seed1/run.json refused: a symbolic link"):
        bd.read_runs(bundle)
    run.unlink()
    with open(run, "wb") as f:  # sparse: the limit is checked before anything is read
        f.truncate(MAX_JSON + 1)
    with pytest.raises(BadBundle, match=f"{MAX_JSON + 1} bytes, more than the {MAX_JSON}"):
        bd.read_runs(bundle)
    run.write_bytes(keep[: len(keep) // 2])
    with pytest.raises(BadBundle, match="seed1/run.json refused: not valid JSON"):
        bd.read_runs(bundle)


# ------------------------------------------------------------------ tables
def _rewrite(path: Path, change) -> None:
    frame = pd.read_parquet(path)
    change(frame)
    frame.to_parquet(path, index=False)


def test_non_finite_costs_fail_report_and_claims_in_one_line(bundle, tmp_path):
    path = seed_dir(bundle, 1) / "disturbance.parquet"
    _rewrite(path, lambda f: f.__setitem__("mean_cost", f["mean_cost"].where(
        f.index != 3, np.nan)))
    proc = run_recipe("claims.py", [f"bundle={bundle}", f"output={tmp_path / 'C.md'}"],
                      cwd=tmp_path, check=False)
    refused(proc, "seed1/disturbance.parquet refused: column 'mean_cost' holds 1 non-finite",
            "row 3: nan")
    assert not (tmp_path / "C.md").exists()
    _rewrite(path, lambda f: f.__setitem__("mean_cost", f["mean_cost"].fillna(np.inf)))
    proc = run_recipe("report.py", [f"bundle={bundle}", f"output_dir={tmp_path / 'out'}"],
                      cwd=tmp_path, check=False)
    refused(proc, "column 'mean_cost' holds 1 non-finite values (row 3: inf)")
    assert not (tmp_path / "out" / "results.csv").exists()


def test_tables_are_checked_for_columns_types_and_damage(bundle):
    d = seed_dir(bundle, 0)
    _rewrite(d / "metrics.parquet", lambda f: f.__setitem__("value", f["value"].astype(str)))
    with pytest.raises(BadBundle, match="metrics.parquet refused: column 'value' is"):
        bd.load_bundle(bundle)
    shutil.copy(PAPER / "runs/reacher/ddpg/seed0/metrics.parquet", d)
    _rewrite(d / "mismatch.parquet", lambda f: f.__setitem__("episodes", f["episodes"] + 0.5))
    with pytest.raises(BadBundle, match="column 'episodes' is float64, not an integer"):
        bd.load_bundle(bundle)
    _rewrite(d / "mismatch.parquet", lambda f: f.drop(columns=["std_cost"], inplace=True))
    with pytest.raises(BadBundle, match=r"lacks columns \['std_cost'\]"):
        bd.load_bundle(bundle)
    shutil.copy(PAPER / "runs/reacher/ddpg/seed0/mismatch.parquet", d)
    data = (d / "mismatch_episodes.parquet").read_bytes()
    (d / "mismatch_episodes.parquet").write_bytes(data[: len(data) // 2])  # truncated
    study = bd.load_bundle(bundle)  # per-episode tables are read when used, and checked then
    with pytest.raises(BadBundle, match="mismatch_episodes.parquet refused: not a readable "
                                        "parquet table"):
        study.episodes("reacher", "mismatch")
    (d / "mismatch_episodes.parquet").write_bytes(data)
    (d / "disturbance.parquet").unlink()  # the run would drop out of the protocol
    with pytest.raises(BadBundle, match=r"seed0/disturbance.parquet refused: missing \(its "
                                        r"run.json says the run was evaluated"):
        bd.load_bundle(bundle)


# ------------------------------------------------------------------ import
def test_import_is_atomic_and_skips_what_the_store_has(bundle, tmp_path, new_store):
    uri = new_store(tmp_path / "store")
    late = seed_dir(bundle, 1) / "attack_training.parquet"
    good = late.read_bytes()
    late.write_bytes(good[:100])
    proc = run_recipe("bundle.py", ["import", f"bundle={bundle}", f"mlflow.tracking_uri={uri}"],
                      cwd=tmp_path, check=False)
    refused(proc, "seed1/attack_training.parquet refused: not a readable parquet table")
    assert all_runs(uri) == []  # the first run was not created either: checked first
    late.write_bytes(good)
    proc = run_recipe("bundle.py", ["import", f"bundle={bundle}", f"mlflow.tracking_uri={uri}"],
                      cwd=tmp_path)
    assert "2 runs imported into experiment 'bundle-paper'" in proc.stdout
    assert "import step 2/2" in proc.stdout  # the progress line
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("bundle-paper")
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"  # classic view
    runs = client.search_runs([exp.experiment_id])
    (parent,) = [r for r in runs if r.data.tags.get("bundle_import") == "true"]
    children = [r for r in runs if r.data.tags.get("source_run_id")]
    assert parent.info.status == "FINISHED" and len(children) == 2
    for r in children:
        assert r.info.status == "FINISHED"
        assert r.data.tags["mlflow.parentRunId"] == parent.info.run_id
        src = seed_dir(bundle, int(r.data.tags["seed"]))
        info = json.loads((src / "run.json").read_text())
        assert r.data.tags["source_run_id"] == info["run_id"] and r.data.params == info["params"]
        m = pd.read_parquet(src / "metrics.parquet")
        for key in ("train/episode_discounted_cost", "train/loss_user"):
            want = m[m["key"] == key].sort_values(["step", "timestamp"])
            hist = sorted(client.get_metric_history(r.info.run_id, key),
                          key=lambda p: (p.step, p.timestamp))
            assert [(p.step, p.timestamp, p.value) for p in hist] == list(
                zip(want["step"], want["timestamp"], want["value"]))
            assert r.data.metrics[key] == want["value"].iloc[-1]  # the latest point
    # again: nothing new; a copy claiming to come from this store: its runs are here
    assert bd.import_bundle(bundle, tracking_uri=uri) == {
        "imported": [], "skipped": ["reacher/ddpg/seed0", "reacher/ddpg/seed1"]}
    here = copy_bundle(tmp_path / "here", runs=RUNS[:1])
    edit_json(seed_dir(here, 0) / "run.json", run_id=children[0].info.run_id)
    assert bd.import_bundle(here, tracking_uri=uri, experiment="other")["imported"] == []
    assert not any(r.info.status == "RUNNING" for r in all_runs(uri))


@pytest.fixture
def tmpfs(tmp_path):
    """``tmpfs(kib) -> a directory on its own tmpfs of that size`` (root only)."""
    mounts = []

    def make(kib: int) -> Path:
        d = tmp_path / f"tmpfs{len(mounts)}"
        d.mkdir()
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={kib}k", "tmpfs", str(d)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip()}): a full disk "
                        "needs root")
        mounts.append(d)
        return d

    yield make
    for d in reversed(mounts):
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def test_import_onto_a_full_disk_fails_in_one_line_and_a_later_import_replaces_it(
        bundle, tmp_path, new_store, tmpfs):
    uri = new_store(tmp_path / "store")
    arts = tmpfs(400)  # the first run's tables and actor need about 1.5 MB
    client = MlflowClient(tracking_uri=uri)
    client.create_experiment("bundle-paper", artifact_location=arts.as_uri())
    proc = run_recipe("bundle.py", ["import", f"bundle={bundle}", f"mlflow.tracking_uri={uri}"],
                      cwd=tmp_path, check=False)
    refused(proc, "No space left on device", "run reacher/ddpg/seed0 is FAILED in the store")
    (failed,) = [r for r in all_runs(uri) if r.data.tags.get("source_run_id")]
    assert failed.info.status == "FAILED" and "later import replaces" in \
        failed.data.tags["failure"]
    (parent,) = [r for r in all_runs(uri) if r.data.tags.get("bundle_import")]
    assert parent.info.status == "FAILED" and parent.data.tags["failure"]
    subprocess.run(["mount", "-o", "remount,size=64m", str(arts)], check=True)
    assert bd.import_bundle(bundle, tracking_uri=uri)["imported"] == ["reacher/ddpg/seed0",
                                                                      "reacher/ddpg/seed1"]
    live = MlflowClient(tracking_uri=uri).search_runs(
        [client.get_experiment_by_name("bundle-paper").experiment_id],
        "tags.source_run_id != ''")
    assert sorted(r.info.status for r in live) == ["FINISHED", "FINISHED"]


def test_calibrate_onto_a_full_disk_keeps_the_bundle(tmpfs, tmp_path):
    root = copy_bundle(tmpfs(1600) / "b", runs=RUNS[:1])
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    filler = root.parent / "filler"
    free = shutil.disk_usage(root).free
    filler.write_bytes(b"\0" * max(free - 2048, 0))
    proc = run_recipe("bundle.py", ["calibrate", f"bundle={root}"], cwd=tmp_path, check=False)
    refused(proc, "cannot write", "No space left on device", "is as it was")
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before


# ------------------------------------------------------------------ temporaries
def test_stale_temporaries_are_skipped_and_swept(bundle):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    algo_dir = seed_dir(bundle, 0).parent
    stale = [algo_dir / f".seed0.{dead}.tmp", algo_dir / f".seed1.{dead}.old",
             seed_dir(bundle, 0) / f".calibration_episodes.parquet.{dead}.tmp"]
    for p in stale[:2]:
        shutil.copytree(seed_dir(bundle, 0), p)
    stale[2].write_bytes(b"half")
    live = algo_dir / ".seed0.1.tmp"  # pid 1 is alive: its writer may still be at work
    live.mkdir()
    assert [r.name for r in scan_runs(bundle)] == ["reacher/ddpg/seed0", "reacher/ddpg/seed1"]
    assert sorted(bd.sweep_temporaries(bundle)) == sorted(stale)
    assert live.exists() and not any(p.exists() for p in stale)


# ------------------------------------------------------------------ published files
def test_scrub_removes_machine_paths_and_keeps_every_number(bundle, tmp_path):
    paths = ("/work/", "/home/", "/tmp/", "/root/")
    for seed in (0, 1):  # as exports before issue 32 wrote them
        path = seed_dir(bundle, seed) / "run.json"
        info = json.loads(path.read_text())
        store, ck = "sqlite:////work/study6/mlflow.db", f"/work/study6/checkpoints/{seed}"
        info["exported_from"] = store
        info["tags"]["checkpoint_dir"] = ck
        info["params"].update({"checkpoint_dir": "None", "mlflow.tracking_uri": store,
                               "resume": "None"})
        info["config"].update({"checkpoint_dir": None, "resume": [ck]})
        info["config"]["mlflow"]["tracking_uri"] = store
        path.write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
    before = {r["seed"]: r for r in bd.read_runs(bundle)}
    proc = run_recipe("bundle.py", ["scrub", f"bundle={bundle}"], cwd=tmp_path)
    assert "machine paths removed from 2 run.json files" in proc.stdout
    for seed, old in before.items():
        text = (seed_dir(bundle, seed) / "run.json").read_text()
        assert not any(p in text for p in paths)
        new = json.loads(text)
        assert new == bd.public_info(old) and new == json.loads(
            (PAPER / "runs/reacher/ddpg" / f"seed{seed}" / "run.json").read_text())
        for key in ("eval_summary", "counters", "start_time", "end_time", "commit"):
            assert new[key] == old[key]
        assert "exported_with" not in new  # versions an old export did not record
    assert bd.scrub_bundle(bundle) == []
    assert not any(p in (PAPER / "manifest.json").read_text() for p in paths)


# ------------------------------------------------------------------ one owner per run
def test_a_second_resume_of_a_running_run_is_refused_in_one_line(tmp_path, store):
    args = ["algo=ddpg", *tiny_overrides(tmp_path, store, total_steps=200)]
    run_recipe("train.py", args, cwd=tmp_path)
    (root,) = (tmp_path / "ck").iterdir()
    stale = root / ".tmp_step_000000300.999999999"  # a dead writer's
    stale.mkdir()
    env = recipe_env()
    first = subprocess.Popen([sys.executable, str(ROOT / "recipes" / "train.py"),
                              f"resume={root}", *args[1:], "total_steps=1000000"],
                             cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    try:
        lock = root / ".lock"
        client = MlflowClient(tracking_uri=store)

        def resumed() -> bool:  # it holds the root and has reopened its run (in this order)
            return (lock.exists() and lock.read_text().strip() == str(first.pid)
                    and client.get_run(root.name).info.status == "RUNNING")

        deadline = time.time() + 600
        while time.time() < deadline and first.poll() is None and not resumed():
            time.sleep(0.1)
        assert first.poll() is None, first.stderr.read()
        assert resumed()
        assert not stale.exists()  # swept under the lock
        second = run_recipe("train.py", [f"resume={root}", *args[1:], "total_steps=400"],
                            cwd=tmp_path, check=False)
        refused(second, f"run {root.name} is in use: process {first.pid} owns its "
                        "checkpoint root")
        assert MlflowClient(tracking_uri=store).get_run(root.name).info.status == "RUNNING"
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=300)
    assert first.returncode == 143
    assert MlflowClient(tracking_uri=store).get_run(root.name).info.status == "KILLED"


def test_a_checkpoint_onto_a_full_disk_fails_in_one_line_with_a_failure_tag(
        tmpfs, tmp_path, store):
    ck = tmpfs(256)  # far less than one checkpoint (networks, optimiser state, replay rows)
    args = ["algo=ddpg", *tiny_overrides(tmp_path, store, total_steps=200)[:-1],
            f"checkpoint_dir={ck}"]
    proc = run_recipe("train.py", args, cwd=tmp_path, check=False)
    line = refused(proc, "cannot write checkpoint", "step_000000100", "No space left on device",
                   "kept: no earlier checkpoint")
    client = MlflowClient(tracking_uri=store)
    (run,) = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert run.info.status == "FAILED" and "cannot write checkpoint" in run.data.tags["failure"]
    assert line.startswith("error: ")
    (root,) = ck.iterdir()
    assert not list(root.glob(".tmp_step_*"))  # the partial write is removed


# ------------------------------------------------------------------ missing checks
def test_bad_experiment_names_and_study_settings_are_refused_in_one_line(tmp_path, store):
    proc = run_recipe("train.py", ["algo=ddpg", *tiny_overrides(tmp_path, store),
                                   "mlflow.experiment=''"], cwd=tmp_path, check=False)
    refused(proc, "mlflow.experiment='' is not allowed: a non-empty experiment name")
    from mmddpg_rl.study import validate_study
    from mmddpg_rl.tracking import ensure_experiment

    with pytest.raises(ConfigError, match=r"\(501 characters\)' is not allowed: .* at most 500"):
        ensure_experiment(store, "x" * 501)
    proc = run_recipe("study.py", ["name=../elsewhere", f"mlflow.tracking_uri={store}",
                                   "dry_run=true"], cwd=tmp_path, check=False)
    refused(proc, "name='../elsewhere' is not allowed", "results/<name>")
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from mmddpg_rl.config_store import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = hydra_compose(config_name="study")
    validate_study(cfg)  # the defaults are fine
    for change, match in ((["name=a/b"], "name='a/b'"), (["name=.."], "name='..'"),
                          (["envs=[]"], r"envs=\[\] is not allowed"),
                          (["algos=[]"], r"algos=\[\] is not allowed"),
                          (["eval_episodes=0"], "eval_episodes=0 is not allowed")):
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            bad = hydra_compose(config_name="study", overrides=change)
        with pytest.raises(ConfigError, match=match):
            validate_study(bad)


def test_a_study_dry_run_leaves_no_run(tmp_path, store):
    run_recipe("study.py", ["name=dry", "seeds=1", "envs=[reacher]", "algos=[ddpg]",
                            f"mlflow.tracking_uri={store}", "dry_run=true", "bundle=null"],
               cwd=tmp_path)
    assert all_runs(store) == []
