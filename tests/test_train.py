"""The training recipe end to end: real Hydra, real MuJoCo, a real SQLite MLflow store."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest
import torch

from conftest import ROOT, compose, only_run, run_recipe, start_script, tiny_overrides
from mmddpg_rl.algorithms import REGISTRY
from mmddpg_rl.checkpoint import load_checkpoint, load_user_policy
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.trainer import train

TIMING = {"train/steps_per_second"}


def history(client, run_id, key):
    return [(m.step, m.value) for m in client.get_metric_history(run_id, key)]


@pytest.mark.parametrize("env", ["reacher", "pusher"])
@pytest.mark.parametrize("algo", sorted(REGISTRY))
def test_recipe_smoke(tmp_path, store, env, algo):
    proc = run_recipe("train.py", [f"env={env}", f"algo={algo}", "seed=3",
                                   *tiny_overrides(tmp_path, store)], cwd=tmp_path)
    assert "mlflow run id:" in proc.stdout
    client, run = only_run(store)
    assert run.info.status == "FINISHED"
    assert run.data.tags["env"] == env and run.data.tags["algo"] == algo
    assert run.data.tags["seed"] == "3"
    params = run.data.params
    assert params["algo.name"] == algo and params["total_steps"] == "300"
    assert params["algo.critic_lr"] == "0.001" and params["env.name"] == env
    metrics = run.data.metrics
    for key in ("train/episode_cost", "train/episode_discounted_cost", "train/steps_per_second"):
        assert key in metrics
    losses = [k for k in metrics if k.startswith("train/loss_")]
    assert losses, metrics.keys()
    if REGISTRY[algo].uses_force or algo in ("pr_ddpg", "nr_ddpg"):
        assert "train/adversary_norm" in metrics and "train/adversary_saturation" in metrics
    steps = [s for s, _ in history(client, run.info.run_id, "train/episode_cost")]
    length = 50 if env == "reacher" else 100
    assert steps == list(range(length, 301, length))
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "checkpoints"} <= arts
    ckpts = {a.path for a in client.list_artifacts(run.info.run_id, "checkpoints")}
    assert "checkpoints/final" in ckpts and len(ckpts) >= 2
    # the periodic checkpoint on disk is complete and loads without executing code
    state, meta, path = load_checkpoint(tmp_path / "ck" / run.info.run_id)
    assert meta["counters"]["step"] == 300 and meta["run_id"] == run.info.run_id
    assert (path / "buffer").is_dir()
    assert all(isinstance(v, torch.Tensor) for v in state["loss"].values())
    # a Hydra working directory was used, yet the store is the configured one
    assert (tmp_path / "outputs").is_dir()
    # what one algorithm's runs log besides (checked on one task: the same code logs both)
    if env == "reacher" and algo == "mmddpg":
        _mmddpg_diagnostics_logged(run)
    if env == "reacher" and algo in ("pr_ddpg", "nr_ddpg"):
        _perturbation_logged_once_the_policy_acts(client, run.info.run_id)


def _mmddpg_diagnostics_logged(run) -> None:
    m = run.data.metrics
    for key in ("train/M1", "train/M2", "train/M1_nonpositive", "train/adversary_norm",
                "train/adversary_saturation", "train/episode_force_norm",
                "train/loss_adversary", "train/loss_user", "train/loss_cost_critic",
                "train/loss_disturbance_critic", "train/objective", "train/M2_nonpositive",
                "train/user_grad_norm", "train/user_grad_norm_median",
                "train/user_grad_norm_max"):
        assert key in m, key
    assert 0 < m["train/user_grad_norm_median"] <= m["train/user_grad_norm_max"]
    assert 0 <= m["train/adversary_saturation"] <= 1
    # the code that trained it, for the results bundle
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    assert run.data.tags["git_commit"] == head and run.data.tags["git_dirty"] in ("true", "false")
    assert 0 < m["train/episode_force_norm"] <= 2 ** 0.5  # within the ±1 N training box


def _perturbation_logged_once_the_policy_acts(client, run_id) -> None:
    """Random warm-up steps execute the drawn action itself (no perturbation); once the
    policy acts, the adversary's mixing moves the executed action away from the user's."""
    gaps = dict(history(client, run_id, "train/episode_action_perturbation"))
    assert sorted(gaps) == [50, 100, 150, 200, 250, 300]
    assert gaps[50] == gaps[100] == 0.0  # learning_starts=100: random actions
    assert all(gaps[s] > 0 for s in (150, 200, 250, 300)), gaps


def test_same_seed_same_metrics(tmp_path, new_store):
    runs = []
    for name in ("a", "b"):
        uri = new_store(tmp_path / name)
        cfg = compose(["algo=mmddpg", *tiny_overrides(tmp_path / name, uri, total_steps=250)])
        train(cfg)
        runs.append(only_run(uri))
    (ca, ra), (cb, rb) = runs
    keys = set(ra.data.metrics) - TIMING
    assert keys == set(rb.data.metrics) - TIMING
    for key in keys:
        assert history(ca, ra.info.run_id, key) == history(cb, rb.info.run_id, key), key


def test_resume_continues_exactly(tmp_path, store, new_store):
    """Stop half way, resume from the checkpoint: the same parameters as an unbroken run."""
    ref_uri = new_store(tmp_path / "ref")
    train(compose(["algo=mmddpg", *tiny_overrides(tmp_path / "ref", ref_uri, total_steps=400)]))
    _, ref_run = only_run(ref_uri)
    ref_state, _, _ = load_checkpoint(tmp_path / "ref" / "ck" / ref_run.info.run_id)

    first = train(compose(["algo=mmddpg", *tiny_overrides(tmp_path, store, total_steps=200)]))
    ckpt = tmp_path / "ck" / first
    cfg = compose(["algo=mmddpg", f"resume={ckpt}", "total_steps=400",
                   *tiny_overrides(tmp_path, store, total_steps=400)])
    assert train(cfg, explicit=["total_steps", "resume"]) == first
    state, meta, _ = load_checkpoint(ckpt)
    assert meta["counters"]["step"] == 400
    for key, value in ref_state["loss"].items():
        assert torch.equal(value, state["loss"][key]), key
    client, run = only_run(store)
    assert [s for s, _ in history(client, first, "train/episode_cost")] == list(range(50, 401, 50))


def test_resume_after_sigkill(tmp_path, store):
    args = ["algo=ddpg", *tiny_overrides(tmp_path, store, total_steps=1500, checkpoint_every=300,
                                         learning_starts=100)]
    proc = start_script("train.py", args, tmp_path)
    ck = tmp_path / "ck"
    deadline = time.time() + 300
    try:
        while time.time() < deadline and proc.poll() is None:
            if list(ck.glob("*/step_000000600/meta.json")):
                break
            time.sleep(0.2)
        assert proc.poll() is None, "training ended before it could be killed"
        time.sleep(1.0)  # let it run (and log) past the checkpoint before the kill
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    run_dir = next(ck.iterdir())
    assert not list(run_dir.glob("step_000001500"))
    run_recipe("train.py", [f"resume={run_dir}", "progress=log"], cwd=tmp_path)
    client, run = only_run(store)
    assert run.info.status == "FINISHED"
    assert [s for s, _ in history(client, run.info.run_id, "train/episode_cost")] == \
        list(range(50, 1501, 50))
    for key in ("train/steps_per_second", "train/loss_critic"):
        steps = [s for s, _ in history(client, run.info.run_id, key)]
        assert len(steps) == len(set(steps)), f"{key} has duplicated steps"
    assert [s for s, _ in history(client, run.info.run_id, "train/steps_per_second")] == \
        list(range(50, 1501, 50))
    _, meta, _ = load_checkpoint(run_dir)
    assert meta["counters"]["step"] == 1500 and meta["final"]


def test_checkpoint_loads_user_policy(tmp_path, store):
    run_id = train(compose(["algo=mmddpg", "env=pusher",
                            *tiny_overrides(tmp_path, store, total_steps=200)]))
    actor, meta = load_user_policy(tmp_path / "ck" / run_id)
    from tensordict import TensorDict

    out = actor(TensorDict({"observation": torch.zeros(4, 23)}, [4]))
    action = out["user", "action"]
    assert action.shape == (4, 7) and action.abs().max() <= 2.0
    assert meta["config"]["env"]["name"] == "pusher"


BAD = [
    (["algo.critic_lr=0"], "algo.critic_lr=0"),
    (["algo.user_lr=-1e-4"], "algo.user_lr=-0.0001"),
    (["batch_size=0"], "batch_size=0"),
    (["batch_size=64", "buffer_size=32"], "batch_size=64"),
    (["learning_starts=500", "total_steps=300"], "learning_starts=500"),
    (["env.body=nope"], "body='nope'"),
    (["env.arm_joints=[joint0,elbow]"], "joint='elbow'"),
    (["algo.tau=2"], "algo.tau=2"),
    (["env.gear_scale=0"], "env.gear_scale=0"),
    (["device=tpu"], "device='tpu'"),
    (["device=cpu:1"], "device='cpu:1'"),
    (["matmul_precision=fast"], "matmul_precision='fast'"),
    *([] if torch.cuda.is_available() else [(["device=cuda"], "no CUDA GPU")]),
]


@pytest.mark.parametrize("overrides,needle", BAD)
def test_bad_input_is_a_clear_error(tmp_path, store, overrides, needle):
    cfg = compose([*tiny_overrides(tmp_path, store), *overrides])
    with pytest.raises(ConfigError) as err:
        train(cfg)
    assert needle in str(err.value)
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=store)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert not runs, "no run may start on bad input"


@pytest.mark.parametrize("args,needle", [
    (["algo.critic_lr=0"], "error: algo.critic_lr=0.0 is not allowed: a finite number > 0"),
    (["env=nope"], "nope"),
    (["algo=nope"], "nope"),
    (["algo.critic_lrr=0.1"], "critic_lrr"),
])
def test_bad_input_from_the_command_line(tmp_path, store, args, needle):
    proc = run_recipe("train.py", [*args, *tiny_overrides(tmp_path, store)], cwd=tmp_path,
                      check=False, timeout=120)
    assert proc.returncode != 0
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr


def test_buffer_checkpoint_keeps_the_rows_not_the_capacity(tmp_path):
    import torch
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from mmddpg_rl.checkpoint import BufferSnapshot, load_buffer

    def new(capacity):
        return TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), batch_size=2)

    ring = new(8)
    ring.extend(TensorDict({"x": torch.arange(11.0)}, [11]))  # wrapped: cursor at 3
    BufferSnapshot.of(ring).dump(tmp_path / "ring")
    again = new(8)
    load_buffer(again, tmp_path / "ring")
    assert len(again) == 8 and again._writer.state_dict() == ring._writer.state_dict()
    assert torch.equal(again.storage[:8]["x"], ring.storage[:8]["x"])
    for b in (ring, again):  # the next write lands in the same slot
        b.extend(TensorDict({"x": torch.tensor([99.0])}, [1]))
    assert torch.equal(again.storage[:8]["x"], ring.storage[:8]["x"])

    big = new(1_000_000)
    big.extend(TensorDict({"x": torch.zeros(10, 50)}, [10]))
    BufferSnapshot.of(big).dump(tmp_path / "big")
    size = sum(f.stat().st_size for f in (tmp_path / "big").rglob("*") if f.is_file())
    assert size < 100_000, size  # 10 rows, not 1e6 preallocated ones (200 MB)
