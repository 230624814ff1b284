"""Any Gymnasium MuJoCo task (issue 30): tasks defined by their YAML, episodes that end
early, and the protocols on a task without a batched kernel, through real MuJoCo, Hydra and
MLflow at tiny budgets."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from mlflow.tracking import MlflowClient

from conftest import compose, run_recipe, tiny_overrides
from mmddpg_rl.checkpoint import checkpoint_steps, load_checkpoint
from mmddpg_rl.envs import TASKS, make_gym_env, task_from_config
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation import evaluate, protocol_grid
from mmddpg_rl.evaluation.rollout import GymnasiumRunner, has_kernel, make_runner
from mmddpg_rl.models import make_actor
from mmddpg_rl.trainer import train, train_seeds


def test_every_named_task_builds_and_its_names_are_in_the_model():
    from mmddpg_rl.envs import check_task

    for name, task in TASKS.items():
        check_task(task)  # every body and joint resolves in the MuJoCo model
        assert task.force_dim == sum(len(f.axes) for f in task.forces), name
    # RARL's set-ups (conf/env/*.yaml, source-tagged there)
    assert [f.body for f in TASKS["halfcheetah"].forces] == ["torso", "bfoot", "ffoot"]
    assert TASKS["walker2d"].force_dim == 4 and TASKS["hopper"].terminates
    assert TASKS["hopper"].max_episode_steps == 1000  # Gymnasium's own limit


def test_the_paper_tasks_keep_their_grids():
    assert len(protocol_grid("reacher", "disturbance")) == 20
    assert protocol_grid("pusher", "disturbance")[0] == {"std_x": 0.5, "std_y": 0.5, "std_z": 0.2}
    # any other task: 0.5, 1 and 2 times the training bound on every force component
    cheetah = protocol_grid("halfcheetah", "disturbance")
    assert [row["std_torso_x"] for row in cheetah] == [2.5, 5.0, 10.0]
    assert len(cheetah[0]) == 6
    assert len(protocol_grid("hopper", "mass_friction")) == 25


def test_old_run_configs_resolve_to_the_named_task():
    old = {"name": "pusher", "gear_scale": 1.0, "damping_scale": 1.0, "body": None,
           "arm_joints": None}
    assert task_from_config(old) == TASKS["pusher"]
    one_body = task_from_config({**old, "body": "tips_arm"})
    assert one_body.body == "tips_arm" and one_body.force_dim == 3


@pytest.mark.parametrize("overrides, needle", [
    (["env=mujoco", "env.id=Antt-v5", "env.bodies=[torso]", "env.force_bound=5"],
     "env.id='Antt-v5'.*Ant-v5"),
    (["env=mujoco", "env.id=Ant-v5", "env.bodies=[tors]", "env.force_bound=5"],
     "body='tors'.*torso"),
    (["env=hopper", "env.arm_joints=[knee]"], "joint='knee'.*thigh_joint"),
    (["env=hopper", "env.force_axes=[xq]"], "env.force_axes='xq'"),
    (["env=hopper", "env.force_bound=-1"], "env.force_bound=-1"),
])
def test_a_wrong_task_is_one_line(tmp_path, store, overrides, needle):
    proc = run_recipe("train.py", [*overrides, "algo=ddpg", *tiny_overrides(tmp_path, store)],
                      tmp_path, check=False)
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    import re

    assert re.search(needle, lines[0]), lines[0]


def test_hopper_trains_through_early_ends(tmp_path, store):
    """`env=hopper algo=mmddpg` trains; its random-action episodes end long before
    Gymnasium's 1000-step limit, each logged as its own episode."""
    run_id = train(compose(["env=hopper", "algo=mmddpg", *tiny_overrides(tmp_path, store)]))
    client = MlflowClient(tracking_uri=store)
    hist = client.get_metric_history(run_id, "train/episode_cost")
    assert len(hist) >= 3  # 300 steps: several episodes ended early
    assert client.get_run(run_id).info.status == "FINISHED"


def test_any_gymnasium_id_trains_by_config_alone(tmp_path, store):
    run_id = train(compose(["env=mujoco", "env.id=Ant-v5", "env.bodies=[torso]",
                            "env.force_bound=5", "algo=rarl",
                            *tiny_overrides(tmp_path, store, total_steps=120,
                                            learning_starts=100)]))
    run = MlflowClient(tracking_uri=store).get_run(run_id)
    assert run.data.tags["env"] == "Ant-v5" and run.info.status == "FINISHED"


def test_seed_batch_on_a_terminating_task_checkpoints_and_resumes_exactly(tmp_path, store,
                                                                          new_store):
    """Episodes of batch mates end on different steps; a due checkpoint truncates them all
    at the next step, so the batch checkpoints, and resuming from such a checkpoint gives
    the unbroken batch's parameters bit for bit."""
    common = ["env=hopper", "algo=ddpg", "seeds=[0,1]"]
    over = dict(total_steps=400, checkpoint_every=100, keep_checkpoints=10)
    ref = train_seeds(compose([*common, *tiny_overrides(tmp_path, store, **over)]))
    steps = sorted(int(p.name[5:]) for p in checkpoint_steps(tmp_path / "ck" / ref[0]))
    assert len(steps) >= 3, steps  # periodic checkpoints happened despite the early ends
    mid = steps[1]
    resume = [str(tmp_path / "ck" / r / f"step_{mid:09d}") for r in ref]
    uri = new_store(tmp_path / "again")
    cfg = compose(["env=hopper", "algo=ddpg", f"resume=[{','.join(resume)}]",
                   *tiny_overrides(tmp_path / "again", uri, **over)])
    again = train(cfg, explicit=["resume"]).split(",")
    for a, b in zip(ref, again):
        want, _, _ = load_checkpoint(tmp_path / "ck" / a)
        # the resumed run keeps the checkpoint folder of the run it continues
        got, meta, _ = load_checkpoint(next(p for p in tmp_path.rglob(b) if p.is_dir()))
        assert meta["counters"]["step"] == 400
        for key, value in want["loss"].items():
            assert torch.equal(value, got["loss"][key]), key


def _hand_episode(actor, task, reset_seed: int, mass: float, friction: float) -> float:
    env = make_gym_env(task, mass_scale=mass, friction_scale=friction)
    obs, _ = env.reset(seed=reset_seed)
    total, discount, steps = 0.0, 1.0, 0
    from mmddpg_rl.evaluation.rollout import _act, policy_mode

    for _ in range(task.max_episode_steps):
        # the runner's own blocked forward: a plain one differs in the last bits, which
        # contacts amplify (evaluation.rollout.run_reference_episode says the same)
        with policy_mode(actor, 1):
            action = _act(actor, torch.as_tensor(obs, dtype=torch.float32)[None],
                          torch.device("cpu"))[0]
        obs, reward, terminated, _, _ = env.step(action, None)
        total += discount * -reward
        discount *= 0.99
        steps += 1
        if terminated:
            break
    return total, steps


def test_tasks_without_a_kernel_evaluate_on_plain_gymnasium_and_stop_at_termination():
    task = TASKS["hopper"]
    assert not has_kernel(task) and has_kernel(TASKS["reacher"])
    assert isinstance(make_runner(task, 2, adversary_force=False), GymnasiumRunner)
    torch.manual_seed(0)
    env = make_gym_env(task)
    actor = make_actor(env.observation_space.shape[0], env.action_space.low,
                       env.action_space.high, out_key=("user", "action"), hidden=(32, 32))
    result = evaluate(actor, "hopper", "mass_friction", episodes=2, progress=False)
    assert list(result.columns[:2]) == ["mass_scale", "friction_scale"] and len(result) == 25
    costs = np.asarray(result.attrs["episode_costs"])
    from mmddpg_rl.evaluation import plan_episodes

    plan = plan_episodes("hopper", "mass_friction", episodes=2)
    lengths = []
    for row in (0, 7, 24):  # a few cells, each played by hand until it terminates
        r = plan.iloc[row * 2]
        want, steps = _hand_episode(actor, task, int(r.reset_seed), r.mass_scale,
                                    r.friction_scale)
        assert costs[row, 0] == pytest.approx(want, abs=1e-9)
        lengths.append(steps)
    assert min(lengths) < task.max_episode_steps  # the runner stopped where they ended
    with pytest.raises(ConfigError, match="protocol='wind'"):
        evaluate(actor, "hopper", "wind")


def test_the_trained_attacker_and_the_family_play_a_task_without_a_kernel():
    """Hopper: no kernel, episodes that terminate, a positive reward. The attacker trains
    through early ends (the bootstrap masked at termination only), its evaluation episodes
    stop where they end (as the plain runner's), and the worst case is at least every
    member's and the attacker's cost."""
    from mmddpg_rl.evaluation.attack import AttackSettings, attack, attack_table
    from mmddpg_rl.evaluation.physics import GymnasiumBatch, make_physics

    task = TASKS["hopper"]
    assert isinstance(make_physics(task, 2), GymnasiumBatch)
    torch.manual_seed(0)
    env = make_gym_env(task)
    actor = make_actor(env.observation_space.shape[0], env.action_space.low,
                       env.action_space.high, out_key=("user", "action"), hidden=(32, 32))
    s = AttackSettings(steps=300, learning_starts=100, batch_size=16, episodes=3,
                       attacker_seeds=(0,), hidden=(32, 32))
    r = attack("hopper", [actor], bound=5.0, settings=s)
    again = attack("hopper", [actor], bound=5.0, settings=s)
    assert r.episodes.equals(again.episodes)  # same arguments, same numbers
    ends = r.train_curve["step"].to_numpy()
    assert len(ends) > 1 and np.all(np.diff(ends) > 0)
    assert np.any(np.diff(np.concatenate([[0], ends])) < task.max_episode_steps)
    e = r.episodes
    nominal = e[e.condition == "nominal"].sort_values("episode")
    for i, row in enumerate(nominal.itertuples()):  # the protocol's episodes, played by hand
        want, _ = _hand_episode(actor, task, int(row.reset_seed), 1.0, 1.0)
        assert row.cost == pytest.approx(want, abs=1e-6), i
    worst = e[e.condition == "worst"].groupby("policy")["cost"].mean()
    for cond in ["attacker", *(m.name for m in task.family)]:
        assert worst[0] >= e[e.condition == cond]["cost"].mean() - 1e-12, cond
    table = attack_table([r])
    assert (table[table.condition == "worst"]["rise"] >= table[table.condition == "attacker"]
            ["rise"].to_numpy() - 1e-12).all()  # a rise means more cost here too (cost < 0)

    # the attacker's loss bootstraps through truncation, not termination: hand-computed in
    # tests/test_baselines.py (test_the_attackers_loss_is_rarls_adversary_half_by_hand)


def test_mmddpg_divides_by_the_size_of_the_cost_mean_where_rewards_are_positive():
    from mmddpg_rl.algorithms.mmddpg import denominator

    assert denominator(compose(["env=hopper", "algo=mmddpg"])) == "abs"
    assert denominator(compose(["env=reacher", "algo=mmddpg"])) == "clamp"  # SPEC §3
    assert denominator(compose(["env=hopper", "algo=mmddpg", "algo.denominator=clamp"])) \
        == "clamp"


@pytest.mark.slow  # a study of its own on Hopper, then four recipes on its bundle
def test_study_bundle_report_claims_and_import_on_a_locomotion_task(tmp_path, store,
                                                                    new_store):
    """The orchestration layer takes a task that terminates and has no batched kernel:
    a tiny study on Hopper is trained, evaluated (RARL's mass × friction grid too) and
    bundled, and the report, the claims and the import read that bundle."""
    bundle = tmp_path / "bundle"
    run_recipe("study.py", ["name=hq", "envs=[hopper]", "algos=[ddpg]", "seeds=2",
                            "total_steps=150", "eval_episodes=1",
                            "protocols=[disturbance,mismatch,mass_friction]",
                            "train_overrides=['learning_starts=100','batch_size=32',"
                            f"'checkpoint_dir={tmp_path / 'ck'}']",
                            f"bundle={bundle}", f"mlflow.tracking_uri={store}"], tmp_path)
    seeds = sorted(p.name for p in (bundle / "runs" / "hopper" / "ddpg").iterdir())
    assert seeds == ["seed0", "seed1"]
    run_recipe("report.py", [f"bundle={bundle}", f"output_dir={tmp_path / 'report'}"],
               tmp_path)
    for run in (bundle / "runs" / "hopper" / "ddpg").iterdir():  # RARL's test conditions too
        assert (run / "mass_friction.parquet").exists() and (run / "mismatch.parquet").exists()
    text = (tmp_path / "report" / "results.md").read_text()
    assert "hopper" in text.lower() and (tmp_path / "report" / "mismatch_hopper.png").exists()
    assert (tmp_path / "report" / "mass_friction_hopper.png").exists()
    assert "mass × friction (RARL's test conditions)" in text
    run_recipe("claims.py", [f"bundle={bundle}", f"output={tmp_path / 'CLAIMS.md'}"], tmp_path)
    text = (tmp_path / "CLAIMS.md").read_text()  # RARL's task: issue 31's claim set
    assert text.startswith("# MMDDPG on RARL's tasks: the claims, checked"), text[:200]
    assert "## R1 hopper" in text and "not evaluated" in text  # DDPG alone: nothing to compare
    uri = new_store(tmp_path / "other")
    run_recipe("bundle.py", ["import", f"bundle={bundle}", f"mlflow.tracking_uri={uri}"],
               tmp_path)
    runs = MlflowClient(tracking_uri=uri).search_runs(
        [e.experiment_id for e in MlflowClient(tracking_uri=uri).search_experiments()],
        "tags.env = 'hopper'")
    assert len(runs) == 2


def test_a_force_label_names_its_own_tasks_axes_in_a_table_of_several():
    """A report of two tasks (HalfCheetah's six force axes, Hopper's two) concatenates their
    grids, so a row carries NaN in the other task's columns: not a force of its own."""
    import pandas as pd

    from mmddpg_rl.plots import force_label
    from mmddpg_rl.report.common import config_label

    cheetah = pd.Series({"std_torso_x": 2.5, "std_torso_z": 2.5, "std_hop_x": float("nan"),
                         "std_cost": 3.0})
    assert force_label(cheetah) == "σ=[2.5,2.5]"
    assert config_label("halfcheetah", "disturbance", cheetah) == "σ=[2.5,2.5]"
