"""Faults a careful user or an attacker hits through the public entry points (issue 13).

Every fault is reproduced for real: crafted checkpoint files (pickles that would write a
marker file), truncated and bit-flipped files, a real SIGTERM to a real training process,
real simultaneous processes into a fresh SQLite store.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from conftest import compose, only_run, run_recipe, signal_train, start_script, tiny_overrides
from mmddpg_rl.checkpoint import (BufferSnapshot, load_checkpoint, load_user_policy,
                                  resolve_checkpoint)
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.trainer import train


class Payload:
    """Unpickling this writes ``marker``: any code path that unpickles it runs code."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


@pytest.fixture(scope="module")
def batch(tmp_path_factory, _template_store):
    """Two seeds trained together (200 steps, checkpoints at 100 and final at 200): each
    seed's checkpoint root, and the store."""
    tmp = tmp_path_factory.mktemp("batch")
    shutil.copyfile(_template_store, tmp / "mlflow.db")
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    ids = train(compose(["algo=ddpg", "seeds=[0,1]",
                         *tiny_overrides(tmp, uri, total_steps=200)])).split(",")
    return [tmp / "ck" / i for i in ids], uri


@pytest.fixture
def ckpt(batch, tmp_path) -> Path:
    """A private copy of seed 0's checkpoint root (step_000000100, step_000000200 = final)."""
    dst = tmp_path / "root"
    shutil.copytree(batch[0][0], dst)
    return dst


def _resume(tmp_path, uri, path):
    return train(compose(["algo=ddpg", f"resume={path}",
                          *tiny_overrides(tmp_path, uri, total_steps=300)]),
                 explicit=["resume", "total_steps"])


# ------------------------------------------------------------------ 1. no code from files
def test_resume_never_unpickles_a_legacy_buffer(ckpt, tmp_path, store):
    """TorchRL's ``ReplayBuffer.loads`` fallback (no writer.json) unpickled prefetch.pkl."""
    marker = tmp_path / "ran"
    buf = ckpt / "step_000000200" / "buffer"
    (buf / "writer.json").unlink()
    (buf / "prefetch.pkl").write_bytes(pickle.dumps(Payload(marker)))
    with pytest.raises(ConfigError, match="prefetch.pkl refused"):
        _resume(tmp_path, store, ckpt / "step_000000200")
    assert not marker.exists()


def test_non_tensor_replay_field_is_refused(ckpt, tmp_path, store):
    """A ``NonTensorData`` field in rows/meta.json: ``TensorDict.load_memmap`` unpickles it."""
    from tensordict import TensorDict

    marker = tmp_path / "ran"
    rows = ckpt / "step_000000200" / "buffer" / "rows"
    meta = json.loads((rows / "meta.json").read_text())
    meta["x"] = {"type": "NonTensorData"}
    (rows / "meta.json").write_text(json.dumps(meta))
    (rows / "x").mkdir()
    (rows / "x" / "meta.json").write_text(json.dumps(
        {"_type": "<class 'tensordict.tensorclass.NonTensorData'>", "_metadata": None,
         "_is_non_tensor": True}))
    (rows / "x" / "other.pickle").write_bytes(pickle.dumps(Payload(marker)))
    with pytest.raises(ConfigError, match=r"rows/meta.json refused: entry 'x'"):
        _resume(tmp_path, store, ckpt / "step_000000200")
    with pytest.raises(ConfigError, match="refused"):
        BufferSnapshot.load(ckpt / "step_000000200" / "buffer")
    assert not marker.exists()
    # the crafted file is live: TensorDict's own loader runs it
    with pytest.raises(Exception):
        TensorDict.load_memmap(rows)
    assert marker.exists()


def test_batch_resume_and_study_and_evaluate_refuse_a_pickle(batch, tmp_path, store):
    roots = []
    for i, root in enumerate(batch[0]):
        roots.append(tmp_path / f"s{i}")
        shutil.copytree(root, roots[-1])
    marker = tmp_path / "ran"
    step = roots[1] / "step_000000100"
    (step / "buffer" / "rows" / "evil.pickle").write_bytes(pickle.dumps(Payload(marker)))
    cfg = compose(["algo=ddpg", f"resume=[{roots[0] / 'step_000000100'},{step}]",
                   *tiny_overrides(tmp_path, store, total_steps=300)])
    with pytest.raises(ConfigError, match="evil.pickle refused"):
        train(cfg, explicit=["resume", "total_steps"])
    # the study resumes from a run's checkpoint root: it gets the newest intact checkpoint
    shutil.copy(step / "buffer" / "rows" / "evil.pickle",
                roots[1] / "step_000000200" / "buffer" / "rows")
    with pytest.raises(ConfigError, match="every checkpoint is damaged"):
        resolve_checkpoint(roots[1])
    # a state.pt that holds something other than tensors (evaluation reads only state.pt)
    torch.save({"loss": Payload(marker)}, roots[0] / "step_000000200" / "state.pt")
    (roots[0] / "step_000000200" / "manifest.json").unlink()  # a crafted one has none
    with pytest.raises(ConfigError, match="state.pt refused: it holds something other "
                                          "than tensors"):
        load_user_policy(roots[0] / "step_000000200")
    assert not marker.exists()


# ------------------------------------------------------------------ 2. non-finite training
def test_diverged_run_fails_loudly(tmp_path, store):
    args = ["algo=mmddpg", "algo.critic_lr=1e30", "algo.user_lr=1e30",
            *tiny_overrides(tmp_path, store, total_steps=400)]
    proc = run_recipe("train.py", args, cwd=tmp_path, check=False, timeout=300)
    assert proc.returncode == 1
    err = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "is not finite at update" in err[0] and "loss_" in err[0], \
        proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    client, run = only_run(store)
    assert run.info.status == "FAILED" and "not finite" in run.data.tags["failure"]
    names = {Path(a.path).name for a in client.list_artifacts(run.info.run_id, "checkpoints")}
    assert "final" not in names
    root = tmp_path / "ck" / run.info.run_id
    kept = sorted(root.glob("step_*"))
    assert kept, "the last finite checkpoint is kept"
    for path in kept:  # every checkpoint on disk is finite and none is final
        state, meta, _ = load_checkpoint(path)
        assert not meta["final"]
        assert all(torch.isfinite(v).all() for v in state["loss"].values()
                   if v.is_floating_point())


def test_non_finite_policy_is_not_evaluated(ckpt):
    path = ckpt / "step_000000200"
    state = torch.load(path / "state.pt", weights_only=True)
    key = next(k for k in state["loss"] if "user" in k and k.endswith("weight"))
    state["loss"][key] = torch.full_like(state["loss"][key], float("nan"))
    torch.save(state, path / "state.pt")
    (path / "manifest.json").unlink()  # as a diverged run's own, intact checkpoint would be
    with pytest.raises(ConfigError, match="non-finite network parameters"):
        load_user_policy(path)


# ------------------------------------------------------------------ 3. damaged checkpoints
def _truncate(path: Path, size: int) -> None:
    with open(path, "r+b") as f:
        f.truncate(size)


@pytest.mark.parametrize("name", ["state.pt", "meta.json"])
def test_truncated_newest_checkpoint_falls_back(ckpt, capsys, name):
    _truncate(ckpt / "step_000000200" / name, 100)
    _, meta, path = load_checkpoint(ckpt)  # the run root: the newest intact one, said so
    assert path.name == "step_000000100" and meta["counters"]["step"] == 100
    warning = capsys.readouterr().err.strip().splitlines()
    assert len(warning) == 1 and "step_000000200" in warning[0] and name in warning[0]
    with pytest.raises(ConfigError, match=f"step_000000200/{name} is damaged"):
        load_checkpoint(ckpt / "step_000000200")  # explicit: refused


def test_truncated_replay_rows_are_refused_and_left_as_they_are(ckpt):
    path = ckpt / "step_000000200"
    obs = path / "buffer" / "rows" / "observation.memmap"
    _truncate(obs, 100)
    for f in ("manifest.json",):  # without the manifest, the sizes alone catch it
        (path / f).unlink()
    with pytest.raises(ConfigError, match=r"observation.memmap is damaged: 100 bytes, its "
                                          r"metadata says \d+"):
        load_checkpoint(path)
    with pytest.raises(ConfigError, match="observation.memmap is damaged"):
        BufferSnapshot.load(path / "buffer")
    assert obs.stat().st_size == 100  # loading never writes into a checkpoint


def test_flipped_replay_byte_fails_the_checksum(ckpt):
    obs = ckpt / "step_000000200" / "buffer" / "rows" / "observation.memmap"
    data = bytearray(obs.read_bytes())
    data[7] ^= 0xFF
    obs.write_bytes(bytes(data))
    with pytest.raises(ConfigError, match="observation.memmap is damaged: its size or SHA-256"):
        load_checkpoint(ckpt / "step_000000200")


# ------------------------------------------------------------------ 4, 6. SIGTERM, copies
def _history_steps(client, run_id, key):
    return sorted(m.step for m in client.get_metric_history(run_id, key))


def test_sigterm_while_runs_open_ends_every_run_killed(tmp_path, store):
    """SIGTERM during setup, before the loop: eight seeds together open eight MLflow runs one
    after the other (seconds), and the signal lands as soon as the first exists. Every run
    opened so far ends KILLED; none is left RUNNING."""
    client = MlflowClient(tracking_uri=store)

    def runs():
        return client.search_runs([e.experiment_id for e in client.search_experiments()])

    signal_train(tmp_path, ["algo=ddpg", "seeds=[0,1,2,3,4,5,6,7]",
                             *tiny_overrides(tmp_path, store, total_steps=100_000)],
                  ready=lambda: bool(runs()))
    opened = runs()
    assert opened and all(r.info.status == "KILLED" for r in opened), \
        [(r.data.tags.get("seed"), r.info.status) for r in opened]
    assert len(opened) < 8  # the signal came while the runs were opening, before the loop


def test_a_signal_waits_for_the_store_call_it_lands_in(store):
    """A real SIGTERM delivered in the middle of a store call (between two of its reads) is
    raised only when the call returns, and the store then takes the write that ends the
    run: no half-finished SQLAlchemy read holds SQLite's lock (the CI failure behind this)."""
    from mmddpg_rl.errors import Terminated
    from mmddpg_rl.tracking import RunTracker, retry
    from mmddpg_rl.trainer import _StopRequest

    tracker = RunTracker(store, "signals")
    done = []

    def call():
        tracker.client.get_run(tracker.run_id)
        os.kill(os.getpid(), signal.SIGTERM)  # the handler runs at the next bytecode
        tracker.client.get_run(tracker.run_id)
        done.append(True)

    stop = _StopRequest()
    stop.install()
    try:
        with pytest.raises(Terminated, match="SIGTERM"):
            retry(call)
    finally:
        stop.uninstall()
    assert done == [True]
    tracker.finish("KILLED")
    assert MlflowClient(tracking_uri=store).get_run(tracker.run_id).info.status == "KILLED"


def test_sigterm_checkpoints_kills_and_resumes(tmp_path, store):
    args = ["algo=ddpg", *tiny_overrides(tmp_path, store, total_steps=100_000,
                                         checkpoint_every=100, keep_checkpoints=1)]
    ck = tmp_path / "ck"
    signal_train(tmp_path, args, ready=lambda: bool(list(ck.glob("*/step_000000300/meta.json"))))
    client, run = only_run(store)
    assert run.info.status == "KILLED"
    run_id = run.info.run_id
    root = ck / run_id
    _, meta, last = load_checkpoint(root)
    stopped = meta["counters"]["step"]
    assert stopped >= 300 and stopped % 50 == 0  # a checkpoint taken on the signal
    # copies in MLflow: bounded by keep_checkpoints (1) besides final; make the newest one
    # incomplete, as a kill between its uploads leaves it
    art = Path(client.get_run(run_id).info.artifact_uri.removeprefix("file://"))
    copies = sorted(p.name for p in (art / "checkpoints").iterdir())
    assert copies == [last.name]
    (art / "checkpoints" / last.name / "meta.json").unlink()
    (art / "checkpoints" / last.name / "manifest.json").unlink()
    (art / "checkpoints" / last.name / ".artifact.uploading.x1").write_bytes(b"")
    from mmddpg_rl.run_evaluation import resolve_policy

    with pytest.raises(ConfigError, match=f"run_id='{run_id}': every checkpoint copy"):
        resolve_policy(run_id=run_id, uri=store)  # an incomplete copy is never chosen
    # resume: repaired, finished, one final copy and at most one periodic one
    run_recipe("train.py", [f"resume={root}", f"total_steps={stopped + 100}"], cwd=tmp_path)
    client, run = only_run(store)
    assert run.info.status == "FINISHED"
    copies = {p.name: sorted(f.name for f in p.iterdir()) for p in (art / "checkpoints").iterdir()}
    assert set(copies) <= {last.name, "final"} | {f"step_{stopped + 50:09d}"} and "final" in copies
    assert all(files == ["manifest.json", "meta.json", "state.pt"] for files in copies.values())
    assert _history_steps(client, run_id, "train/episode_cost") == \
        list(range(50, stopped + 101, 50))
    actor, meta = resolve_policy(run_id=run_id, uri=store)
    assert meta["final"]


# ------------------------------------------------------------------ 5. concurrent new store
def test_simultaneous_runs_into_a_new_store(tmp_path):
    uri = f"sqlite:///{tmp_path / 'fresh.db'}"  # no template: the schema is created now
    procs = [start_script("train.py", [
        "algo=ddpg", f"seed={i}", *tiny_overrides(tmp_path / str(i), uri, total_steps=60,
                                                   learning_starts=50, log_every=30,
                                                   checkpoint_every=60)], tmp_path)
        for i in range(3)]
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [e[-1500:] for e in errors]
    client = MlflowClient(tracking_uri=uri)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert sorted(r.info.status for r in runs) == ["FINISHED"] * 3


# ------------------------------------------------------------------ 7, 8. bad input up front
@pytest.mark.parametrize("uri,needle", [
    ("garbage", "mlflow.tracking_uri='garbage' is not allowed"),
    ("garbage://x", "mlflow.tracking_uri='garbage://x' is not allowed"),
    ("http://127.0.0.1:9", "a reachable MLflow server"),
    ("sqlite:///{tmp}/nowhere/deeper/x.db", "does not exist; create it first"),
])
def test_tracking_uri_is_checked_up_front(tmp_path, uri, needle):
    uri = uri.format(tmp=tmp_path)
    cfg = compose(tiny_overrides(tmp_path, uri))
    start = time.time()
    with pytest.raises(ConfigError, match=needle) as err:
        train(cfg)
    assert time.time() - start < 30 and "\n" not in str(err.value)
    assert not (tmp_path / "nowhere").exists() and not (tmp_path / "ck").exists()


def test_replay_too_large_for_memory_is_refused_before_a_run(tmp_path, store):
    # (`buffer_size=1e12` is a float: Hydra refuses it for the integer key already)
    cfg = compose(tiny_overrides(tmp_path, store, buffer_size=10**12))
    with pytest.raises(ConfigError, match=r"buffer_size=.* is not allowed: at most \d+ here"):
        train(cfg)
    client = MlflowClient(tracking_uri=store)
    assert not client.search_runs([e.experiment_id for e in client.search_experiments()])


# ------------------------------------------------------------------ 9. schemas not options
def test_schemas_are_not_group_options(tmp_path, store):
    proc = run_recipe("train.py", ["env=env_schema", *tiny_overrides(tmp_path, store)],
                      cwd=tmp_path,
                      check=False, timeout=120)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "Could not find 'env/env_schema'" in proc.stderr
    assert "MissingMandatoryValue" not in proc.stderr
    from hydra.errors import MissingConfigException

    with pytest.raises(MissingConfigException, match="algo/mmddpg_schema"):
        compose(["algo=mmddpg_schema"])


def test_a_step_moved_aside_by_a_killed_swap_goes_back(tmp_path):
    """``files.swap_in`` moves a checkpoint step aside before renaming its rewrite in; a kill
    between the two leaves ``.step_X.<pid>.old`` and no ``step_X``. The run's next owner
    puts the old step back (no checkpoint lost), drops one whose rewrite did land, and sweeps
    the half-written temporaries."""
    from mmddpg_rl.checkpoint import own_run

    root = tmp_path / "run"
    for name, text in ((".step_000000200.999.old", "old 200"), (".step_000000100.998.old",
                                                                 "old 100"),
                       ("step_000000100", "new 100"), (".tmp_step_000000300.997", "half")):
        (root / name).mkdir(parents=True)
        (root / name / "meta.json").write_text(text)
    own_run(root)
    assert sorted(p.name for p in root.iterdir() if p.name != ".lock") == [
        "step_000000100", "step_000000200"]
    assert (root / "step_000000200" / "meta.json").read_text() == "old 200"
    assert (root / "step_000000100" / "meta.json").read_text() == "new 100"
