"""The attack protocol's worst case (mmddpg_rl.evaluation.attack_family, docs/attack.md "The
worst case"): on each task it is at least as bad as every member of the task's family of
state-feedback attackers and as the trained attacker; every member raises a published
policy's cost over nominal; the family's definitions are checked in one line; the published
bundle's attack tables carry every attacker and the worst."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from conftest import ROOT
from mmddpg_rl.envs import TASKS
from mmddpg_rl.envs.specs import task_from_definition
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation.attack import AttackResult, AttackSettings, add_family, attack
from mmddpg_rl.evaluation.attack_family import WORST, with_worst
from mmddpg_rl.run_tags import attack_node

PAPER = ROOT / "results" / "paper"
ENVS = ("reacher", "pusher")
#: a short attacker budget and a few episodes: the rule, not the attacker's strength
SHORT = AttackSettings(steps=200, learning_starts=100, batch_size=16, episodes=4)


def published(env: str, algo: str = "ddpg", seed: int = 0):
    from mmddpg_rl.bundle import load_user_actor

    return load_user_actor(PAPER, env, algo, seed)[0]


def check_worst(episodes: pd.DataFrame, family: list[str]) -> None:
    """Per policy: the worst case's mean cost is at least every family member's, the trained
    attacker's (over its seeds) and each attacker seed's, and its episodes are those of the
    attacker it names."""
    for policy, g in episodes.groupby("policy"):
        mean = g.groupby("condition")["cost"].mean()
        # the same episodes' mean, summed in another order, may differ in its last bit
        worst = mean[WORST] * (1 + 1e-12)
        for c in [*family, "attacker"]:
            assert worst >= mean[c], (policy, c, worst, mean[c])
        seeds = g[g.condition == "attacker"].groupby("attacker_seed")["cost"].mean()
        assert (worst >= seeds).all(), (policy, worst, seeds)
        w = g[g.condition == WORST].sort_values("episode")
        source = w["worst_of"].iloc[0]
        assert (w["worst_of"] == source).all()
        if source.startswith("attacker_seed"):
            src = g[(g.condition == "attacker")
                    & (g.attacker_seed == int(source[len("attacker_seed"):]))]
        else:
            assert source in family
            src = g[g.condition == source]
        assert np.array_equal(src.sort_values("episode")["cost"].to_numpy(),
                              w["cost"].to_numpy())
        assert np.isclose(mean[WORST], max(seeds.max(), *(mean[c] for c in family)),
                          rtol=1e-12, atol=0)


@pytest.mark.parametrize("env", ENVS)
def test_the_worst_case_is_at_least_as_bad_as_every_attacker(env):
    bound = TASKS[env].default_attack_bounds[-1]
    family = [m.name for m in TASKS[env].family]
    r = attack(env, [published(env), published(env, "mmddpg")], bound=bound, settings=SHORT)
    e = r.episodes
    assert set(e.condition) == {"nominal", "random", "attacker", *family, WORST}
    check_worst(e, family)
    s = r.summary().set_index(["policy", "condition"])
    for policy in (0, 1):
        assert s.loc[(policy, WORST), "worst_of"] in {*family, "attacker_seed0",
                                                       "attacker_seed1"}
        assert s.loc[(policy, WORST), "std_attacker_seeds"] == 0.0  # one attacker


@pytest.mark.parametrize("env", ENVS)
def test_every_family_member_raises_a_published_policys_cost(env):
    """At the task's largest attack bound, on the published DDPG seed 0 (10 episodes): every
    member's mean cost is above the nominal one, by at least 10 %."""
    bound = TASKS[env].default_attack_bounds[-1]
    res = attack(env, [published(env)], bound=bound,
                 settings=AttackSettings(steps=101, learning_starts=100, batch_size=16,
                                         episodes=10))
    mean = res.episodes.groupby("condition")["cost"].mean()
    for m in TASKS[env].family:
        assert mean[m.name] > 1.1 * mean["nominal"], (m.name, mean.to_dict())


@pytest.mark.parametrize("env", ENVS)
def test_the_published_attack_tables_carry_every_attacker_and_the_worst(env):
    """Every published attacked run: each bound has nominal, random, the trained attacker,
    every family member and the worst case; the worst is at least every attacker's mean;
    every member raised the cost at the largest bound for most policies."""
    from mmddpg_rl.bundle_format import scan_runs

    family = [m.name for m in TASKS[env].family]
    runs = [r for r in scan_runs(PAPER) if r.env == env]
    assert len(runs) == 50
    raised = {m: 0 for m in family}
    for run in runs:
        t = run.table("attack.parquet")
        e = run.table("attack_episodes.parquet")
        trained = e.condition.isin(["nominal", "random", "attacker"]).to_numpy()
        assert trained[:trained.sum()].all(), run.name  # the published rows keep their numbers
        tagged = [int(x) for x in attack_node(run.info["tags"]["eval_attack"])[
            "attacker_seeds"]]
        more = run.info.get("seeds_in_bundle") or {}
        for bound, g in t.groupby("bound"):
            assert sorted(g.condition) == sorted(["nominal", "random", "attacker", *family,
                                                  WORST]), (run.name, bound)
            check_worst(e[e.bound == bound].assign(policy=0), family)
            # the attacker seeds are the tag's, and those added in the bundle at their bound
            want = tagged + (more.get("attacker_seeds", []) if more.get("bound") == bound
                             else [])
            have = e[(e.bound == bound) & (e.condition == "attacker")]["attacker_seed"]
            assert sorted(set(have)) == sorted(want), (run.name, bound)
        if env == "pusher":  # issue 32 item 4: two more seeds at Pusher's largest bound
            assert more == {**more, "bound": 2.0, "attacker_seeds": [2, 3]}, run.name
        top = t[t.bound == t.bound.max()].set_index("condition")["rise"]
        for m in family:
            raised[m] += int(top[m] > 0)
    assert all(v >= 45 for v in raised.values()), raised


def test_with_worst_picks_the_strongest_single_attacker():
    rows = []
    for policy, costs in ((0, {"attacker": [1, 5], "push": [3, 3]}),
                          (1, {"attacker": [1, 1], "push": [2, 2]})):
        for cond, seeds in costs.items():
            for k, c in enumerate(seeds):
                for ep in range(2):  # two episodes: the member's mean 3, seed 1's mean 5
                    rows.append({"policy": policy, "condition": cond,
                                 "attacker_seed": k if cond == "attacker" else -1,
                                 "episode": ep, "reset_seed": ep, "cost": float(c + ep)})
    out = with_worst(pd.DataFrame(rows).drop_duplicates(
        ["policy", "condition", "attacker_seed", "episode"]), ("push",))
    w = out[out.condition == WORST]
    assert w.groupby("policy")["worst_of"].first().to_dict() == {0: "attacker_seed1",
                                                                  1: "push"}
    assert w[w.policy == 0]["cost"].tolist() == [5.0, 6.0]  # not the best of each episode
    again = with_worst(out, ("push",))  # a worst case already there is replaced
    assert (again.condition == WORST).sum() == (out.condition == WORST).sum()


GOOD = {"id": "Reacher-v5", "bodies": ["fingertip"], "force_axes": ["xy"], "force_bound": 1.0,
        "max_episode_steps": 50}


@pytest.mark.parametrize("family, needle", [
    ("push", "env.attack_family='push'"),
    ([], "env.attack_family=[]"),
    ([{"name": "Bad Name", "kind": "away", "terms": [{"from": "a", "to": "b"}]}],
     "env.attack_family[0].name="),
    ([{"name": "worst", "kind": "against_velocity", "body": "fingertip"}],
     "env.attack_family[0].name='worst'"),
    ([{"name": "a", "kind": "against_velocity", "body": "fingertip"},
      {"name": "a", "kind": "along_velocity", "body": "fingertip"}],
     "env.attack_family[1].name='a'"),
    ([{"name": "a", "kind": "shove", "body": "fingertip"}], "env.attack_family[0].kind='shove'"),
    ([{"name": "a", "kind": "away", "terms": []}], "env.attack_family[0].terms=[]"),
    ([{"name": "a", "kind": "away", "terms": [{"from": "fingertip"}]}],
     "env.attack_family[0].terms[0].to=None"),
    ([{"name": "a", "kind": "away", "terms": [{"from": "x", "to": "x"}]}],
     "env.attack_family[0].terms[0].to='x'"),
    ([{"name": "a", "kind": "away", "terms": [{"from": "x", "to": "y", "weight": -1}]}],
     "env.attack_family[0].terms[0].weight=-1"),
    ([{"name": "a", "kind": "against_velocity"}], "env.attack_family[0].body=None"),
    ([{"name": "a", "kind": "against_velocity", "body": "fingertip", "terms": []}],
     "env.attack_family[0].terms=[]"),
])
def test_a_bad_family_definition_is_one_line(family, needle):
    with pytest.raises(ConfigError) as err:
        task_from_definition("t", {**GOOD, "attack_family": family})
    msg = str(err.value)
    assert needle in msg and "\n" not in msg, msg


def test_an_unknown_body_of_a_member_is_one_line_naming_it():
    from dataclasses import replace

    task = task_from_definition("t", {**GOOD, "attack_family": [
        {"name": "a", "kind": "away", "terms": [{"from": "fingertip", "to": "nowhere"}]}]})
    import torch

    from mmddpg_rl.algorithms import user_actor_for
    from mmddpg_rl.config import AlgoConfig
    from mmddpg_rl.envs import make_env

    e = make_env("reacher", init_tracker=False)
    torch.manual_seed(0)
    user = user_actor_for(e, AlgoConfig(name="ddpg"))
    e.close()
    with pytest.raises(ConfigError) as err:
        attack(replace(task, name="reacher"), [user], bound=1.0,
               settings=AttackSettings(steps=2, learning_starts=1, batch_size=1, episodes=1))
    msg = str(err.value)
    assert "'nowhere'" in msg and "fingertip" in msg and "\n" not in msg, msg


def test_the_tasks_define_their_family():
    assert [m.name for m in TASKS["reacher"].family] == [
        "away_from_target", "against_velocity", "along_velocity"]
    assert [m.name for m in TASKS["pusher"].family] == [
        "wrist_from_object", "cost_gradient", "object_from_goal", "against_velocity"]
    # a task without one: against the pushed body's velocity
    assert [(m.kind, m.body) for m in TASKS["hopper"].family] == [("against_velocity",
                                                                   TASKS["hopper"].body)]


def test_add_family_refuses_policies_other_than_the_attacked_ones():
    """The nominal costs are played again: other policies (or another order) are refused,
    not merged."""
    env = "reacher"
    e = pd.read_parquet(PAPER / "runs" / env / "ddpg" / "seed0" / "attack_episodes.parquet")
    e = e[(e.bound == 1.0) & e.condition.isin(["nominal", "random", "attacker"])]
    e = e.drop(columns=["bound", "worst_of"], errors="ignore").assign(policy=0)
    with pytest.raises(ConfigError) as err:
        add_family(AttackResult(env, 1.0, e, pd.DataFrame()), [published(env, "rarl")])
    assert "nominal costs" in str(err.value) and "\n" not in str(err.value)


def test_the_worst_case_function_is_not_shadowed_by_a_module():
    """``evaluation.worst_case`` is the function (api.py): a submodule of that name, once
    imported, replaced it in the package and broke run_evaluation in-process."""
    import mmddpg_rl.evaluation.attack_family  # noqa: F401
    from mmddpg_rl.evaluation import worst_case

    assert callable(worst_case)


@pytest.mark.parametrize("args,needle", [
    (["env=pusher", "seeds=2,3"], "usage:"),  # more seeds need their bound
    (["env=pusher", "bound=two", "seeds=2"], "bound='two'"),
    (["env=pusher", "bound=2", "seeds=1"], "attacker_seeds=[1]"),  # seed 1 is published
    (["env=pusher", "bound=2", "seeds=5", "budget=2"], "usage:"),
])
def test_the_worst_case_recipe_refuses_bad_input_in_one_line(tmp_path, args, needle):
    """Refused before any attack: nothing in the bundle changes (it is the published one)."""
    from conftest import run_recipe

    proc = run_recipe("worst_case.py", [str(PAPER), *args], cwd=tmp_path, check=False)
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
