"""Where a run computes: ``device`` and ``matmul_precision`` (mmddpg_rl/runtime.py).

The CUDA tests run only where a GPU is present; on CPU-only machines (this project's CI) they
are skipped, and the CPU path they share is covered by every other training test.
"""

from __future__ import annotations

import json

import pytest
import torch
from mlflow.tracking import MlflowClient

from conftest import compose, only_run, tiny_overrides
from mmddpg_rl import trainer
from mmddpg_rl.checkpoint import load_checkpoint
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.runtime import resolve_device
from mmddpg_rl.trainer import train

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


def test_resolve_device():
    assert resolve_device("cpu") == torch.device("cpu")
    for bad in ("tpu", "cpu:1", "gpu", ""):
        with pytest.raises(ConfigError, match="cpu, cuda or cuda:N"):
            resolve_device(bad)
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="no CUDA GPU"):
            resolve_device("cuda:0")
    else:
        with pytest.raises(ConfigError, match="cuda:0 .."):
            resolve_device(f"cuda:{torch.cuda.device_count()}")


def test_matmul_precision_holds_during_training_only(tmp_path, store, monkeypatch):
    seen = []
    update = trainer.update

    def recording(*args, **kwargs):
        seen.append(torch.get_float32_matmul_precision())
        return update(*args, **kwargs)

    monkeypatch.setattr(trainer, "update", recording)
    before = torch.get_float32_matmul_precision()
    train(compose(["algo=ddpg", "matmul_precision=medium",
                   *tiny_overrides(tmp_path, store, total_steps=150)]))
    assert seen and set(seen) == {"medium"}
    assert torch.get_float32_matmul_precision() == before
    _, run = only_run(store)
    assert run.data.params["matmul_precision"] == "medium"


def test_matmul_precision_cannot_change_on_resume(tmp_path, store):
    first = train(compose(["algo=ddpg", *tiny_overrides(tmp_path, store, total_steps=200)]))
    cfg = compose(["algo=ddpg", f"resume={tmp_path / 'ck' / first}", "matmul_precision=medium",
                   *tiny_overrides(tmp_path, store, total_steps=300)])
    with pytest.raises(ConfigError, match="matmul_precision='medium' cannot change on resume"):
        train(cfg, explicit=["resume", "matmul_precision", "total_steps"])


def test_checkpoint_of_an_older_version_is_refused_in_one_line(tmp_path, store):
    """A checkpoint whose config lacks a key of this version (an older version wrote it) is
    refused before anything starts, naming the keys; no default is guessed for them."""
    first = train(compose(["algo=ddpg", *tiny_overrides(tmp_path, store, total_steps=200)]))
    ckpt = next((tmp_path / "ck" / first).glob("step_*"))
    meta = json.loads((ckpt / "meta.json").read_text())
    del meta["config"]["matmul_precision"], meta["config"]["algo"]["tau"]
    (ckpt / "meta.json").write_text(json.dumps(meta))
    (ckpt / "manifest.json").unlink()
    cfg = compose(["algo=ddpg", f"resume={ckpt}", *tiny_overrides(tmp_path, store,
                                                                    total_steps=300)])
    with pytest.raises(ConfigError, match=r"^resume=.* is not allowed.*lacks "
                       r"\['matmul_precision', 'algo.tau'\], so an older version wrote it"):
        train(cfg, explicit=["resume", "total_steps"])
    _, meta, _ = load_checkpoint(tmp_path / "ck" / first)
    assert meta["counters"]["step"] == 200  # nothing was trained


def _params_after(tmp_path, store, overrides):
    run = train(compose(overrides))
    state, _, _ = load_checkpoint(tmp_path / "ck" / run)
    return state


@cuda
@pytest.mark.parametrize("algo", ["ddpg", "mmddpg"])
def test_cuda_run_trains_resumes_exactly(tmp_path, store, new_store, algo):
    """On a GPU: everything but MuJoCo on the device; a resumed run equals an unbroken one."""
    ref_uri = new_store(tmp_path / "ref")
    ref = _params_after(tmp_path / "ref", ref_uri, [f"algo={algo}", "device=cuda",
                        *tiny_overrides(tmp_path / "ref", ref_uri, total_steps=400)])
    first = train(compose([f"algo={algo}", "device=cuda",
                           *tiny_overrides(tmp_path, store, total_steps=200)]))
    cfg = compose([f"algo={algo}", f"resume={tmp_path / 'ck' / first}", "device=cuda",
                   *tiny_overrides(tmp_path, store, total_steps=400)])
    train(cfg, explicit=["resume", "total_steps"])
    state, meta, _ = load_checkpoint(tmp_path / "ck" / first)
    assert meta["counters"]["step"] == 400 and "cuda_rng" in state
    for key, value in ref["loss"].items():
        assert torch.equal(value, state["loss"][key]), key
    client, run = only_run(store)
    assert client.get_metric_history(run.info.run_id, "train/loss_critic")


@cuda
def test_cuda_seeds_together(tmp_path, store):
    runs = train(compose(["algo=mmddpg", "device=cuda", "seeds=[0,1]",
                          *tiny_overrides(tmp_path, store, total_steps=200)])).split(",")
    assert len(runs) == 2
    client = MlflowClient(tracking_uri=store)
    for run_id in runs:
        assert client.get_run(run_id).info.status == "FINISHED"

