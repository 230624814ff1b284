"""The trained attacker (mmddpg_rl.evaluation.attack): it never touches the user, it is
reproducible, it refuses bad input in one line, and against a trained policy it hurts more
than random forces of the same bound."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import torch

from conftest import ROOT
from mmddpg_rl.algorithms import user_actor_for
from mmddpg_rl.config import AlgoConfig
from mmddpg_rl.envs import TASKS, make_env
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation.attack import AttackSettings, attack
from mmddpg_rl.evaluation.grids import as_task

TINY = AttackSettings(steps=150, learning_starts=100, batch_size=16, episodes=3)


def actors(env: str, k: int = 1, seed: int = 0):
    e = make_env(env, init_tracker=False)
    torch.manual_seed(seed)
    out = [user_actor_for(e, AlgoConfig(name="ddpg")) for _ in range(k)]
    e.close()
    return out


def test_attack_never_changes_the_user_and_repeats_exactly():
    users = actors("reacher", 2)
    before = [{k: v.clone() for k, v in u.state_dict().items()} for u in users]
    rng_before = torch.random.get_rng_state()
    first = attack("reacher", users, bound=1.0, settings=TINY)
    for u, b in zip(users, before):
        for k, v in u.state_dict().items():
            assert torch.equal(v, b[k]), k  # bitwise: the user's parameters are untouched
        assert all(p.grad is None for p in u.parameters())
    assert torch.equal(torch.random.get_rng_state(), rng_before)  # the caller's RNG too
    again = attack("reacher", users, bound=1.0, settings=TINY)
    assert first.episodes.equals(again.episodes)
    assert first.train_curve.equals(again.train_curve)
    e = first.episodes
    family = [m.name for m in TASKS["reacher"].family]  # and the worst case (test_worst_case)
    assert set(e["condition"]) == {"nominal", "random", "attacker", *family, "worst"}
    n_att = 2 * len(TINY.attacker_seeds) * TINY.episodes
    assert (e.condition == "attacker").sum() == n_att
    assert (e.condition == "nominal").sum() == (e.condition == "random").sum() == 2 * 3
    assert all((e.condition == f).sum() == 2 * 3 for f in [*family, "worst"])
    assert e.groupby("episode")["reset_seed"].nunique().eq(1).all()  # same seeds throughout
    s = first.summary()
    assert len(s) == 2 * (4 + len(family)) and set(s.columns) >= {
        "policy", "condition", "mean", "std_episodes", "std_attacker_seeds", "worst_of"}


@pytest.mark.parametrize("kwargs, needle", [
    (dict(bound=0.0), "bound=0.0"),
    (dict(bound=-1.0), "bound=-1.0"),
    (dict(bound=1.0, body="no_such_body"), "body='no_such_body'"),
    (dict(bound=1.0, settings=AttackSettings(steps=10, learning_starts=10)),
     "attack.learning_starts=10"),
    (dict(bound=1.0, settings=AttackSettings(hidden=())), "attack.hidden=[]"),
    (dict(bound=1.0, settings=AttackSettings(hidden=(64, 0))), "attack.hidden=[64, 0]"),
    (dict(bound=1.0, settings=AttackSettings(algo=AlgoConfig(name="attack",
                                                             actor_hidden=[64, 64]))),
     "attack.algo.actor_hidden=[64, 64]"),  # not read: the width is attack.hidden
])
def test_attack_refuses_bad_input_in_one_line(kwargs, needle):
    with pytest.raises(ConfigError) as err:
        attack("reacher", actors("reacher"), **kwargs)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_attack_refuses_a_policy_of_the_other_task():
    with pytest.raises(ConfigError, match="users\\[0\\]"):
        attack("reacher", actors("pusher"), bound=1.0, settings=TINY)


class Killed(Exception):
    pass


def test_a_killed_batch_reruns_only_the_bound_it_was_on(tmp_path, monkeypatch):
    from dataclasses import replace

    from mmddpg_rl import run_evaluation as rev
    from mmddpg_rl.evaluation import attack as attack_module
    from mmddpg_rl.evaluation.attack import attack_key

    users, bounds = actors("reacher", 2), [1.0, 2.0]
    fresh = rev.attack_results(users, "reacher", bounds, TINY, progress=False, resume_dir=None)
    real, calls = attack_module.attack, []

    def attack_until(kill_at):
        def run(env, u, *, bound, **kw):
            calls.append(bound)
            if bound == kill_at:
                raise Killed
            return real(env, u, bound=bound, **kw)
        return run

    monkeypatch.setattr(rev, "attack", attack_until(2.0))  # where run_evaluation calls it
    with pytest.raises(Killed):  # killed while attacking at the second bound
        rev.attack_results(users, "reacher", bounds, TINY, progress=False, resume_dir=tmp_path)
    calls.clear()
    monkeypatch.setattr(rev, "attack", attack_until(None))
    again = rev.attack_results(users, "reacher", bounds, TINY, progress=False,
                               resume_dir=tmp_path)
    assert calls == [2.0]  # the first bound is read back, not attacked again
    for a, b in zip(fresh, again, strict=True):  # and the numbers are those of one run
        assert a.bound == b.bound
        pd.testing.assert_frame_equal(a.episodes, b.episodes)
        pd.testing.assert_frame_equal(a.train_curve, b.train_curve)
    # other policies or other settings are other attacks
    key = attack_key("reacher", users, 1.0, TINY)
    assert key == attack_key("reacher", actors("reacher", 2), 1.0, TINY)
    assert len({key, attack_key("reacher", users[:1], 1.0, TINY),
                attack_key("reacher", actors("reacher", 2, seed=1), 1.0, TINY),
                attack_key("reacher", users, 2.0, TINY),
                attack_key("reacher", users, 1.0, replace(TINY, episodes=4))}) == 5
    rev.forget_attack_results(users, "reacher", bounds, TINY, resume_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []


# The published DDPG policies (results/paper, seed 0) at a bound where forces can hurt
# them (results/attack_scan): a short attacker budget already beats random forces there.
PUBLISHED = {"reacher": (300.0, AttackSettings(steps=1200, learning_starts=300, episodes=10)),
             "pusher": (2.0, AttackSettings(steps=600, learning_starts=200, episodes=10))}


@pytest.mark.parametrize("env", sorted(PUBLISHED))
def test_attacker_beats_random_forces_on_a_published_policy(env):
    from mmddpg_rl.bundle import load_user_actor

    bound, settings = PUBLISHED[env]
    user, _ = load_user_actor(ROOT / "results" / "paper", env, "ddpg", 0)
    s = attack(env, [user], bound=bound, settings=settings).summary().set_index("condition")
    # on the same episode seeds: the attacker's mean cost, and the worse attacker seed too
    worst_seed = s.loc["attacker", "mean"] - s.loc["attacker", "std_attacker_seeds"]
    assert worst_seed > s.loc["random", "mean"] * 1.1, s
    assert s.loc["random", "mean"] > 0 and s.loc["nominal", "mean"] > 0


def test_scan_stops_at_the_first_bound_that_hurts(tmp_path):
    from mmddpg_rl.bundle import load_user_actor
    from mmddpg_rl.evaluation.attack_scan import scan_bounds, write_scan

    user, _ = load_user_actor(ROOT / "results" / "paper", "pusher", "ddpg", 0)
    settings = PUBLISHED["pusher"][1]
    result = scan_bounds("pusher", user, bounds=[0.02, 2.0, 5.0], settings=settings)
    assert list(result.table.bound) == [0.02, 2.0]  # 5 N is never run
    low, high = result.table.attacker_rise
    assert low < 0.2 <= high and result.bound == 2.0
    paths = write_scan(result, tmp_path, source="pusher/ddpg/seed0", command="test",
                       seconds=1.0)
    assert all(Path(p).exists() for p in paths)
    md = (tmp_path / "pusher.md").read_text()
    assert "**2 N**" in md and "over |nominal|" in md and "torch 2." in md
    # the commit is the one the scan started at, given by the recipe, not HEAD at the end
    write_scan(result, tmp_path, source="s", command="t", seconds=1.0, code=("abc123", True))
    assert "at commit `abc123` (local changes)" in (tmp_path / "pusher.md").read_text()
    with pytest.raises(ConfigError, match=r"bounds.*\[2\.0, 1\.0\].*increasing"):
        scan_bounds("pusher", user, bounds=[2.0, 1.0])


def test_a_scan_judged_on_the_worst_case_stops_where_the_worst_case_hurts(tmp_path):
    """``judge="worst"``: the bound is the first whose worst case (the trained attacker's
    seeds and the task's family) reaches the threshold; the worst case is never below the
    trained attacker's mean over its seeds, and the page says what was judged."""
    from mmddpg_rl.bundle import load_user_actor
    from mmddpg_rl.evaluation.attack_scan import scan_bounds, write_scan

    user, _ = load_user_actor(ROOT / "results" / "paper", "pusher", "ddpg", 0)
    # a budget too short for the trained attacker to matter: the family's push decides
    settings = AttackSettings(steps=200, learning_starts=100, episodes=6)
    result = scan_bounds("pusher", user, bounds=[0.02, 2.0, 5.0], settings=settings,
                         judge="worst")
    t = result.table
    assert (t.worst_rise >= t.attacker_rise - 1e-12).all(), t
    hurt = t.worst_rise >= 0.2
    assert hurt.iloc[-1] and not hurt.iloc[:-1].any(), t  # stopped at the first that hurts
    assert result.bound == t.bound.iloc[-1] and result.bound < 5.0
    assert set(t.worst_of) <= {"attacker_seed0", "attacker_seed1",
                               *(m.name for m in as_task("pusher").family)}
    write_scan(result, tmp_path, source="pusher/ddpg/seed0", command="test", seconds=1.0)
    md = (tmp_path / "pusher.md").read_text()
    assert "worst case (the strongest" in md and "| worst_rise | worst_of |" in md
    with pytest.raises(ConfigError, match=r"judge.*'best'.*\['attacker', 'worst'\]"):
        scan_bounds("pusher", user, bounds=[2.0], judge="best")


def test_the_scan_recipe_attacks_the_algorithm_it_is_given(tmp_path):
    """``algo`` is the training config group, so the scan names its policy's algorithm
    ``algorithm=`` (``algo=`` was a Hydra error); one the bundle lacks is one line."""
    from conftest import run_recipe

    bad = run_recipe("attack_scan.py", [f"bundle={ROOT / 'results' / 'paper'}", "task=pusher",
                                        "algorithm=td3", f"output={tmp_path / 'scan'}", "torch_threads=1"],
                     cwd=tmp_path, check=False)
    assert bad.returncode == 2 and "td3" in bad.stderr, bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "scan").exists()
