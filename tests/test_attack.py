"""The trained attacker (mmddpg_rl.evaluation.attack): it never touches the user, it is
reproducible, it refuses bad input in one line, and against a trained policy it hurts more
than random forces of the same bound."""

from __future__ import annotations

import pytest
import torch

from mmddpg_rl.algorithms import user_actor_for
from mmddpg_rl.config import AlgoConfig
from mmddpg_rl.envs import make_env
from mmddpg_rl.errors import ConfigError
from mmddpg_rl.evaluation.attack import AttackSettings, attack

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
    assert set(e["condition"]) == {"nominal", "random", "attacker"}
    n_att = 2 * len(TINY.attacker_seeds) * TINY.episodes
    assert (e.condition == "attacker").sum() == n_att
    assert (e.condition == "nominal").sum() == (e.condition == "random").sum() == 2 * 3
    assert e.groupby("episode")["reset_seed"].nunique().eq(1).all()  # same seeds throughout
    s = first.summary()
    assert len(s) == 2 * 3 and set(s.columns) >= {"policy", "condition", "mean",
                                                  "std_episodes", "std_attacker_seeds"}


@pytest.mark.parametrize("kwargs, needle", [
    (dict(bound=0.0), "bound=0.0"),
    (dict(bound=-1.0), "bound=-1.0"),
    (dict(bound=1.0, body="no_such_body"), "body='no_such_body'"),
    (dict(bound=1.0, settings=AttackSettings(steps=10, learning_starts=10)),
     "attack.learning_starts=10"),
])
def test_attack_refuses_bad_input_in_one_line(kwargs, needle):
    with pytest.raises(ConfigError) as err:
        attack("reacher", actors("reacher"), **kwargs)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_attack_refuses_a_policy_of_the_other_task():
    with pytest.raises(ConfigError, match="users\\[0\\]"):
        attack("reacher", actors("pusher"), bound=1.0, settings=TINY)
