"""MMDDPG, the paper's fractional minimax DDPG against a force adversary (SPEC §3)."""

from __future__ import annotations

from dataclasses import dataclass

from omegaconf import MISSING

from ..config import AlgoConfig, check_number
from ..envs import ADVERSARY_ACTION, USER_ACTION
from ..objectives import FractionalMinimaxLoss
from .base import Algorithm, Parts, critic_for, force_players, player_parts, register


@dataclass
class MMDDPGConfig(AlgoConfig):
    """The normaliser ``D = max(M, δ) + ε`` (values and sources: conf/algo/mmddpg.yaml)."""

    name: str = "mmddpg"
    eps: float = MISSING  # ε > 0
    floor: float = MISSING  # the floor's ρ >= 0: δ = ρ·mean(stage)/(1−γ); 0 = off

    @classmethod
    def check(cls, a) -> None:
        super().check(a)
        check_number("algo.eps", a.eps, "a finite number > 0", lambda v: v > 0)
        check_number("algo.floor", a.floor, "a number >= 0 (0 = no floor)", lambda v: v >= 0)


def build(cfg, env) -> Parts:
    a = cfg.algo
    user, adversary, policy, bound = force_players(env, a)
    q1 = critic_for(env, a, [USER_ACTION, ADVERSARY_ACTION], "cost_value")
    q2 = critic_for(env, a, [ADVERSARY_ACTION], "disturbance_value")
    loss = FractionalMinimaxLoss(user, adversary, q1, q2, eps=a.eps, floor=a.floor,
                                 gamma=a.gamma, adversary_bound=bound)
    return player_parts(loss, a, policy, user, ("cost_critic", "disturbance_critic"))


ALGORITHM = register(Algorithm("mmddpg", build, MMDDPGConfig, uses_force=True, label="MMDDPG",
                               proposed=True))
