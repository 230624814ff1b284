"""recipes/study.py on a tiny grid: trains, evaluates, skips finished work, resumes."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import run_recipe, study_args, study_config, study_runs


def test_study_trains_evaluates_and_restarts(tiny_study, tmp_path):
    # the session's tiny study (conftest.py), a first invocation that trained its 2 x 2 runs
    assert "4 runs — 0 done, 0 evaluate, 0 resume, 4 train" in tiny_study.out, tiny_study.out
    store = tiny_study.copy(tmp_path).uri  # its checkpoints in tmp_path/ck, as study_args's
    client, runs, parents = study_runs(store)
    first = {(r.data.tags["algo"], r.data.tags["seed"]): r.info.run_id for r in runs}
    assert len(first) == 4 and len(parents) == 1

    # the grid grown by a seed: only the missing combinations run
    out = run_recipe("study.py", study_args(tmp_path, store, 3), cwd=tmp_path).stdout
    assert "4 done" in out and "2 train" in out
    client, runs, _ = study_runs(store)
    assert len(runs) == 6
    for r in runs:
        assert r.info.status == "FINISHED" and r.data.tags["evaluated"] == "true"
        assert "eval/disturbance/worst_cost" in r.data.metrics
        assert r.data.tags["mlflow.parentRunId"] == parents[0].info.run_id
        key = (r.data.tags["algo"], r.data.tags["seed"])
        if key in first:
            assert first[key] == r.info.run_id  # finished work was not redone
    assert {r.data.tags["seed"] for r in runs if r.info.run_id not in first.values()} == {"2"}

    # an interrupted run is resumed from its checkpoint, a not-yet-evaluated one evaluated
    # (runs trained here: a copied run's checkpoint still names the shared study's store)
    by_key = {(r.data.tags["algo"], r.data.tags["seed"]): r for r in runs}
    victim = by_key["mmddpg", "2"]
    client.set_terminated(victim.info.run_id, "KILLED")
    unevaluated = by_key["ddpg", "2"]
    from mmddpg_rl.evaluation import PAPER_PROTOCOLS as PROTOCOLS  # what evaluate_at_end plays

    assert set(unevaluated.data.tags["eval_protocols"].split(",")) == set(PROTOCOLS)
    assert unevaluated.data.tags["eval_episodes"] == "2"
    client.set_tag(unevaluated.info.run_id, "eval_protocols", "mismatch")  # a partial look
    out = run_recipe("study.py", study_args(tmp_path, store, 3), cwd=tmp_path).stdout
    assert "4 done, 1 evaluate, 1 resume, 0 train" in out
    client, runs, _ = study_runs(store)
    assert len(runs) == 6 and all(r.info.status == "FINISHED" for r in runs)

    # nothing left: a further invocation does nothing new
    out = run_recipe("study.py", study_args(tmp_path, store, 3), cwd=tmp_path).stdout
    assert "6 done, 0 evaluate, 0 resume, 0 train" in out
    _, _, parents = study_runs(store)  # the study's parent ends with each invocation
    assert [p.info.status for p in parents] == ["FINISHED"]
    # another training budget is another study's business
    out = run_recipe("study.py", study_args(tmp_path, store, 1, dry_run="true",
                                            total_steps=200), cwd=tmp_path).stdout
    assert "0 done, 0 evaluate, 0 resume, 2 train" in out
    _, _, parents = study_runs(store)  # a dry run opened no parent and left none RUNNING
    assert [p.info.status for p in parents] == ["FINISHED"]


def test_study_rejects_bad_grid(tmp_path, store):
    proc = run_recipe("study.py", ["algos=[ddpg,sac]", f"mlflow.tracking_uri={store}"],
                      cwd=tmp_path, check=False)
    assert proc.returncode == 2 and "sac" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow  # trains a batch, stops it and resumes it
def test_study_trains_an_algos_seeds_together(tmp_path, store, capsys):
    from mmddpg_rl.study import run_study

    args = study_args(tmp_path, store, 2, algos="[rarl]", jobs=1)
    run_study(study_config(args + ["dry_run=true"]), tmp_path / "logs")  # as the recipe plans
    assert "would train: reacher/rarl/seeds0,1" in capsys.readouterr().out
    out = run_recipe("study.py", args, cwd=tmp_path).stdout
    assert "train reacher/rarl/seeds0,1" in out
    _, runs, _ = study_runs(store)
    assert sorted(r.data.tags["seed"] for r in runs) == ["0", "1"]
    for r in runs:
        assert r.info.status == "FINISHED" and r.data.tags["evaluated"] == "true"
        assert r.data.tags["seeds_trained_together"] == "0,1"
        assert "eval/mismatch/worst_cost" in r.data.metrics
    run_study(study_config(args + ["dry_run=true"]), tmp_path / "logs")
    assert "2 done, 0 evaluate, 0 resume, 0 train" in capsys.readouterr().out
    # the batch was stopped (both runs KILLED): its seeds resume together, as one job
    client, _, _ = study_runs(store)
    for r in runs:
        client.set_terminated(r.info.run_id, "KILLED")
    out = run_recipe("study.py", args, cwd=tmp_path).stdout
    assert "2 resume" in out and "resume reacher/rarl/seeds0,1" in out, out
    _, runs, _ = study_runs(store)
    assert len(runs) == 2 and all(r.info.status == "FINISHED" for r in runs)


def test_study_pieces_keep_their_batches():
    """``batch_seeds`` groups by seed block, whatever else is done, so pieces run in any
    order train every seed with the same batch mates; bad piece specs are refused."""
    import pytest
    from omegaconf import OmegaConf

    from mmddpg_rl.errors import ConfigError
    from mmddpg_rl.config import StudyConfig
    from mmddpg_rl.study import Job, together, validate_study

    def train(*seeds):
        return [Job("reacher", "mmddpg", s, "train") for s in seeds]

    assert [j.seeds for j in together(train(0, 1, 2, 3, 4), 2)] == [(0, 1), (2, 3), (4,)]
    # seed 2 already done elsewhere: 3 still trains without a new mate
    assert [j.seeds for j in together(train(0, 1, 3, 4), 2)] == [(0, 1), (3,), (4,)]
    assert [j.seeds for j in together(train(0, 1, 3, 4))] == [(0, 1, 3, 4)]

    cfg = OmegaConf.structured(StudyConfig(algos=["ddpg"]))
    validate_study(OmegaConf.merge(cfg, {"batch_seeds": 4, "only_seeds": [0, 9]}))
    attack = ["disturbance", "mismatch", "attack"]
    for bad, needle in (({"batch_seeds": 0}, "batch_seeds"), ({"only_seeds": [10]}, "only_seeds"),
                        ({"only_seeds": []}, "only_seeds"), ({"protocols": ["attack"]},
                                                             "protocols=\\['attack'\\]"),
                        ({"protocols": [*attack, "attack"]}, "protocols"),
                        ({"protocols": attack, "attack": {"bounds": [-1.0]}}, "attack.bounds"),
                        ({"protocols": attack, "attack": {"steps": 0}}, "attack.steps=0"),
                        ({"protocols": ["disturbance", "mismatch", "wind"]}, "wind"),
                        ({"protocols": ["mismatch", "mass_friction"]}, "mass_friction")):
        with pytest.raises(ConfigError, match=needle):
            validate_study(OmegaConf.merge(cfg, bad))


def test_study_evaluates_what_a_run_lacks():
    """The evaluate command runs only the protocols a run lacks, with the study's attack
    settings; an attacked run is done only at the settings (and results) it was tagged."""
    from omegaconf import OmegaConf

    from mmddpg_rl.config import StudyConfig
    from mmddpg_rl.study import (Job, attack_tag, command, missing_protocols, run_threads,
                                 validate_study)

    cfg = OmegaConf.merge(OmegaConf.structured(StudyConfig(algos=["ddpg"])), {
        "protocols": ["disturbance", "mismatch", "attack"], "eval_episodes": 2,
        "attack": {"bounds": [1.0], "steps": 150, "learning_starts": 100}})
    validate_study(cfg)
    cmd = command(Job("reacher", "ddpg", 0, "evaluate", "rid", protocols=("attack",)), cfg,
                  "sqlite:///x.db", "parent")
    assert "protocols=[attack]" in cmd and "attack.bounds=[1.0]" in cmd
    assert "attack.steps=150" in cmd and "attack.attacker_seeds=[0,1]" in cmd
    # an evaluation job gets its share of the cores as a training job does (two attackers
    # at torch's default threads on two cores stall each other)
    share = f"torch_threads={run_threads(cfg)}"
    assert share in cmd
    bundled = Job("reacher", "ddpg", 0, "evaluate", None, protocols=("attack",), in_bundle=True)
    assert share in command(bundled, cfg, "sqlite:///x.db", "parent", bundle=Path("b"))
    node = OmegaConf.to_container(cfg.attack)
    metrics = {"eval/attack/b1/attacker_cost": 3.5, "eval/mismatch/mean_cost": 3.0}
    paper = {"eval_protocols": "disturbance,mismatch", "eval_episodes": "2"}
    assert missing_protocols(paper, metrics, cfg, "reacher") == ("attack",)
    tags = {**paper, "eval_protocols": "attack,disturbance,mismatch",
            "eval_attack": attack_tag(node, "reacher", metrics)}
    assert tags["eval_attack"].startswith("bounds=1 steps=150 learning_starts=100 ")
    assert missing_protocols(tags, metrics, cfg, "reacher") == ()
    # attacked again (other results), or asked at other settings: not done any more
    assert missing_protocols(tags, {**metrics, "eval/attack/b1/attacker_cost": 3.6}, cfg,
                             "reacher") == ("attack",)
    other = OmegaConf.merge(cfg, {"attack": {"episodes": 4}})
    assert missing_protocols(tags, metrics, other, "reacher") == ("attack",)
    assert missing_protocols({**tags, "eval_episodes": "paper"}, metrics, cfg, "reacher") == (
        "disturbance", "mismatch")
    paper_only = OmegaConf.merge(cfg, {"protocols": ["disturbance", "mismatch"]})
    assert missing_protocols(paper, {}, paper_only, "reacher") == ()
    # RARL's test conditions: evaluated after training, like the attack, at the study's count
    from mmddpg_rl.study import after_training, wanted_protocols

    rarl = OmegaConf.merge(cfg, {"protocols": ["mass_friction", "disturbance", "mismatch",
                                               "attack"]})
    validate_study(rarl)
    assert wanted_protocols(rarl) == ("disturbance", "mismatch", "mass_friction", "attack")
    assert after_training(rarl) == ("mass_friction", "attack")
    assert after_training(paper_only) == ()
    assert missing_protocols(paper, metrics, rarl, "reacher") == ("mass_friction", "attack")
    assert missing_protocols({**tags, "eval_protocols": "attack,disturbance,mass_friction,"
                              "mismatch"}, metrics, rarl, "reacher") == ()
    assert missing_protocols({**tags, "eval_episodes": "paper"}, metrics, rarl, "reacher") == (
        "disturbance", "mismatch", "mass_friction")
    # the task's default bounds are written out in the tag
    assert attack_tag({}, "pusher", {}).startswith("bounds=0.5,1,2 steps=20000 ")
    # and a tag reads back as the node it was written from (attack_seeds_bundle's settings)
    from mmddpg_rl.errors import ConfigError
    from mmddpg_rl.run_tags import attack_node

    back = attack_node(tags["eval_attack"])
    assert attack_tag(back, "reacher", metrics) == tags["eval_attack"]
    assert back["bounds"] == [1.0] and back["attacker_seeds"] == [0, 1]
    for bad in ("", "bounds=1 steps=150; results x", "bounds=a " + tags["eval_attack"][9:]):
        with pytest.raises(ConfigError, match="eval_attack="):
            attack_node(bad)


def test_study_runs_a_piece(tmp_path, store):
    args = study_args(tmp_path, store, 5, algos="[mmddpg]", jobs=1, batch_seeds=2,
                      only_seeds="[1,2,3]", dry_run="true")
    out = run_recipe("study.py", args, cwd=tmp_path).stdout
    assert "3 runs — 0 done, 0 evaluate, 0 resume, 3 train" in out, out
    assert "would train: reacher/mmddpg/seed1\n" in out
    assert "would train: reacher/mmddpg/seeds2,3" in out


def test_the_rarl_task_study_config_plans_its_batches(tmp_path, store, capsys):
    """conf/study_rarl_tasks.yaml (issue 31, docs/rarl_study.md): RARL's two tasks, DDPG,
    TD3, RARL and MMDDPG, 5 seeds each as one batch per (task, algo), evaluated on RARL's
    test conditions too; a dry run plans it and trains nothing."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from conftest import ROOT
    from mmddpg_rl.config_store import register_configs
    from mmddpg_rl.study import after_training, run_study

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = hydra_compose("study_rarl_tasks", overrides=[
            f"mlflow.tracking_uri={store}", "dry_run=true", "bundle=null"])
    assert after_training(cfg) == ("mass_friction",)
    jobs = run_study(cfg, tmp_path / "logs")
    assert len(jobs) == 40 and {j.action for j in jobs} == {"train"}
    out = capsys.readouterr().out
    assert out.count("would train: ") == 8 and "halfcheetah/mmddpg/seeds0,1,2,3,4" in out
