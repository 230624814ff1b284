"""MMDDPG, the paper's fractional minimax DDPG against a force adversary (SPEC §3)."""

from __future__ import annotations

from dataclasses import dataclass

from omegaconf import MISSING

from ..config import AlgoConfig
from ..envs import ADVERSARY_ACTION, USER_ACTION
from ..errors import bad_value, check_args
from ..objectives import FractionalMinimaxLoss
from .base import Algorithm, Parts, critic_for, force_players, player_parts, register
from omegaconf import OmegaConf
from ..envs import task_from_config


@dataclass
class MMDDPGConfig(AlgoConfig):
    """The normaliser ``D = max(M, δ) + ε`` (values and sources: conf/algo/mmddpg.yaml)."""

    name: str = "mmddpg"
    eps: float = MISSING  # ε > 0
    floor: float = MISSING  # the floor's ρ >= 0: δ = ρ·mean(stage)/(1−γ); 0 = off
    # D1 from M1: clamp = max(M1, 0) (SPEC §3), abs = |M1| (costs < 0: docs/design.md);
    # auto: abs on a task whose rewards are positive (env.positive_rewards), else clamp
    denominator: str = "auto"

    @classmethod
    def check(cls, a) -> None:
        super().check(a)
        check_args(FractionalMinimaxLoss.ARGS, {"eps": a.eps, "floor": a.floor}, "algo.")
        allowed = ("auto", *FractionalMinimaxLoss.DENOMINATORS)
        if a.get("denominator", "auto") not in allowed:
            raise bad_value("algo.denominator", a.denominator, f"one of {list(allowed)}")


def denominator(cfg) -> str:
    """The run's D1 rule: ``algo.denominator``, ``auto`` resolved from the run's task."""
    choice = cfg.algo.get("denominator", "auto")
    if choice != "auto":
        return choice


    env = cfg.env
    env = OmegaConf.to_container(env, resolve=True) if OmegaConf.is_config(env) else env
    return "abs" if task_from_config(env).positive_rewards else "clamp"


def build(cfg, env) -> Parts:
    a = cfg.algo
    user, adversary, policy, bound = force_players(env, a)
    q1 = critic_for(env, a, [USER_ACTION, ADVERSARY_ACTION], "cost_value")
    q2 = critic_for(env, a, [ADVERSARY_ACTION], "disturbance_value")
    loss = FractionalMinimaxLoss(user, adversary, q1, q2, eps=a.eps, floor=a.floor,
                                 denominator=denominator(cfg), gamma=a.gamma,
                                 adversary_bound=bound)
    return player_parts(loss, a, policy, user, ("cost_critic", "disturbance_critic"))


ALGORITHM = register(Algorithm("mmddpg", build, MMDDPGConfig, uses_force=True, label="MMDDPG",
                               proposed=True))
