"""RARL in its DDPG form (SPEC §3, the paper's Algorithm 2): two critics on the cost, one
per player, against a force adversary."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

from omegaconf import MISSING

from ..config import AlgoConfig
from ..envs import ADVERSARY_ACTION, USER_ACTION
from ..errors import check_number
from ..objectives import RARLLoss
from .base import (Algorithm, Parts, alternating, critic_for, force_players, player_parts,
                   register)


@dataclass
class RARLConfig(AlgoConfig):
    """How the players take turns (value and sources: conf/algo/rarl.yaml)."""

    name: str = "rarl"
    alternate_every: int = MISSING  # 0: both every step; N: N user steps, N adversary steps

    @classmethod
    def check(cls, a) -> None:
        super().check(a)
        check_number("algo.alternate_every", a.alternate_every, "an integer >= 0 (0 = off)",
                     lambda v: v >= 0, integer=True)


def build(cfg, env) -> Parts:
    a = cfg.algo
    user, adversary, policy, bound = force_players(env, a)
    q1 = critic_for(env, a, [USER_ACTION], "user_value")
    q2 = critic_for(env, a, [ADVERSARY_ACTION], "adversary_value")
    loss = RARLLoss(user, adversary, q1, q2, gamma=a.gamma, adversary_bound=bound)
    schedule = None  # alternate_every = 0: every loss every update (paper Algorithm 2)
    if a.alternate_every:
        schedule = partial(alternating, every=int(a.alternate_every),
                           always=("loss_user_critic", "loss_adversary_critic"),
                           first=("loss_user",), second=("loss_adversary",))
    return player_parts(loss, a, policy, user, ("user_critic", "adversary_critic"),
                        schedule=schedule)


ALGORITHM = register(Algorithm("rarl", build, RARLConfig, uses_force=True, label="RARL"))
