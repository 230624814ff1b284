"""recipes/evaluate.py on a tiny trained run: tables, figures and metrics land in MLflow."""

from __future__ import annotations

import pandas as pd
import pytest

from conftest import compose, only_run, run_recipe, tiny_overrides
from mmddpg_rl.envs import task_spec
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation.attack_family import WORST, family_conditions
from mmddpg_rl.run_evaluation import resolve_policy
from mmddpg_rl.trainer import train


@pytest.fixture(scope="module")
def trained(tmp_path_factory, _template_store):
    import shutil

    tmp = tmp_path_factory.mktemp("trained")
    shutil.copyfile(_template_store, tmp / "mlflow.db")
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    run_id = train(compose(["algo=rarl", *tiny_overrides(tmp, uri, total_steps=150,
                                                         learning_starts=100)]))
    return tmp, uri, run_id


def test_evaluate_recipe_logs_into_the_training_run(trained):
    tmp, uri, run_id = trained
    out = tmp / "eval_out"
    proc = run_recipe("evaluate.py", [f"run_id={run_id}", f"mlflow.tracking_uri={uri}",
                                      "episodes=3", "progress=false", f"output_dir={out}"],
                      cwd=tmp)
    assert "eval/disturbance/worst_cost" in proc.stdout
    client, run = only_run(uri)
    m = run.data.metrics
    for protocol in ("disturbance", "mismatch"):
        for stat in ("mean_cost", "worst_cost", "nominal_cost"):
            assert f"eval/{protocol}/{stat}" in m
    table = pd.read_csv(out / "disturbance.csv")
    assert len(table) == 20 and (table["episodes"] == 3).all()
    assert m["eval/disturbance/worst_cost"] == pytest.approx(table["mean_cost"].max())
    heat = pd.read_csv(out / "mismatch.csv")
    assert len(heat) == 25
    episodes = pd.read_csv(out / "mismatch_episodes.csv")
    assert len(episodes) == 75 and "discounted_cost" in episodes
    arts = {a.path for a in client.list_artifacts(run_id, "eval")}
    for name in ("disturbance.csv", "disturbance_episodes.csv", "disturbance.png",
                 "disturbance.svg", "mismatch.csv", "mismatch.png"):
        assert f"eval/{name}" in arts
    assert run.data.tags["evaluated"] == "true"


def test_evaluate_from_checkpoint_path(trained, tmp_path):
    tmp, uri, run_id = trained
    proc = run_recipe("evaluate.py", [f"checkpoint={tmp / 'ck' / run_id}", "protocols=[mismatch]",
                                      f"mlflow.tracking_uri={uri}", "episodes=2",
                                      "progress=false", f"output_dir={tmp_path}"], cwd=tmp_path)
    assert "eval/mismatch/worst_cost" in proc.stdout
    assert (tmp_path / "mismatch.png").exists() and not (tmp_path / "disturbance.csv").exists()


def test_clear_errors(trained, store, tmp_path):
    tmp, uri, run_id = trained
    with pytest.raises(ConfigError, match="exactly one"):
        resolve_policy()
    with pytest.raises(ConfigError, match="nope"):
        resolve_policy(run_id="nope", uri=uri)
    # a run that exists but never reached a checkpoint
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=store)
    exp = client.create_experiment("x")
    empty = client.create_run(exp).info.run_id
    with pytest.raises(ConfigError, match="no checkpoint"):
        resolve_policy(run_id=empty, uri=store)
    proc = run_recipe("evaluate.py", [f"run_id={run_id}", f"mlflow.tracking_uri={uri}",
                                      "protocols=[wind]", f"output_dir={tmp_path}"],
                      cwd=tmp_path, check=False)
    assert proc.returncode == 2 and "wind" in proc.stderr and "Traceback" not in proc.stderr


def test_training_can_evaluate_at_end(tmp_path, store):
    run_id = train(compose(["algo=ddpg", "evaluate_at_end=true", "eval_episodes=2",
                            *tiny_overrides(tmp_path, store, total_steps=150,
                                            learning_starts=100)]))
    client, run = only_run(store)
    assert "eval/mismatch/worst_cost" in run.data.metrics
    assert "eval/disturbance.csv" in {a.path for a in client.list_artifacts(run_id, "eval")}


ATTACK_TINY = ["protocols=[attack]", "attack.bounds=[1.0]", "attack.steps=150",
               "attack.learning_starts=100", "attack.batch_size=16", "attack.episodes=2",
               "attack.attacker_seeds=[0]", "progress=false"]


def test_evaluate_recipe_attack_protocol(trained, tmp_path, monkeypatch):
    tmp, uri, run_id = trained
    _, run = only_run(uri)
    before = run.data.tags.get("eval_protocols"), run.data.tags.get("eval_episodes")
    partial = tmp_path / "partial"  # where finished bounds wait until the run holds them
    monkeypatch.setenv("MMDDPG_ATTACK_PARTIAL", str(partial))
    proc = run_recipe("evaluate.py", [f"run_id={run_id}", *ATTACK_TINY,
                                      f"mlflow.tracking_uri={uri}", f"output_dir={tmp_path}"],
                      cwd=tmp_path)
    assert "eval/attack/b1/attacker_cost" in proc.stdout
    assert partial.is_dir() and list(partial.iterdir()) == []  # saved, then forgotten
    _, run = only_run(uri)
    assert run.data.metrics["eval/attack/b1/attacker_cost"] > 0
    # the attack adds to what was evaluated; the paper protocols' episode count stays
    assert run.data.tags["eval_protocols"] == ",".join(sorted(
        {"attack", *(before[0].split(",") if before[0] else [])}))
    assert run.data.tags.get("eval_episodes") == before[1]
    table = pd.read_csv(tmp_path / "attack.csv")
    family = family_conditions(task_spec("reacher"))  # beside the trained attacker (issue 32)
    assert list(table["condition"])[:3] == ["nominal", "random", "attacker"]
    assert sorted(table["condition"][3:]) == sorted([*family, WORST])
    assert (table["bound"] == 1.0).all() and table.loc[0, "rise"] == 0.0
    worst = table.set_index("condition").loc[WORST, "mean"]
    assert worst >= table[table["condition"].isin(["attacker", *family])]["mean"].max() - 1e-9
    episodes = pd.read_csv(tmp_path / "attack_episodes.csv")
    assert len(episodes) == 2 * (4 + len(family))
    assert (tmp_path / "attack.png").exists() and (tmp_path / "attack_training.csv").exists()


def test_evaluate_refuses_bad_attack_settings_and_a_checkpoint_without_user(trained, tmp_path):
    import shutil

    import torch

    from mmddpg_rl.checkpoint import MANIFEST, STATE, resolve_checkpoint, write_manifest

    tmp, uri, run_id = trained
    ck = [f"checkpoint={tmp / 'ck' / run_id}", f"mlflow.tracking_uri={uri}",
          f"output_dir={tmp_path}"]
    proc = run_recipe("evaluate.py", ck + [*ATTACK_TINY, "attack.bounds=[0]"], cwd=tmp_path,
                      check=False)
    assert proc.returncode == 2 and "bound=0.0" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    # a checkpoint whose networks hold no user actor (a crafted or foreign file)
    src = resolve_checkpoint(tmp / "ck" / run_id)
    bad = tmp_path / "bad" / src.name
    shutil.copytree(src, bad)
    state = torch.load(bad / STATE, weights_only=True)
    state["loss"] = {k: v for k, v in state["loss"].items() if not k.startswith("user_actor")}
    torch.save(state, bad / STATE)
    (bad / MANIFEST).unlink()
    write_manifest(bad)  # consistent again: only the missing networks are wrong
    proc = run_recipe("evaluate.py", [f"checkpoint={bad}", f"mlflow.tracking_uri={uri}",
                                      *ATTACK_TINY, f"output_dir={tmp_path}"], cwd=tmp_path,
                      check=False)
    assert proc.returncode == 2 and "holds no user actor" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_a_run_trained_on_another_body_is_told_the_protocols_push_the_tasks():
    from mmddpg_rl.run_evaluation import protocol_body_notes

    assert protocol_body_notes({"name": "reacher", "body": None, "arm_joints": None}) == []
    assert protocol_body_notes({"name": "pusher", "body": "r_wrist_roll_link"}) == []
    (body, joints) = protocol_body_notes({"name": "reacher", "body": "body1",
                                          "arm_joints": ["joint0"]})
    assert body == "trained with env.body='body1'; the protocols push 'fingertip' (SPEC §4)"
    assert joints.startswith("trained with env.arm_joints=['joint0']; the mismatch protocol "
                             "scales the damping of ['joint0', 'joint1']")
