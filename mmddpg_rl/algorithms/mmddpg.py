"""MMDDPG, the paper's fractional minimax DDPG against a force adversary (SPEC §3)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from omegaconf import MISSING

from ..config import AlgoConfig
from ..envs import ADVERSARY_ACTION, USER_ACTION
from ..errors import bad_value, check_args
from ..objectives import FractionalMinimaxLoss
from ..objectives.common import half_mse
from .base import Algorithm, Floor, Parts, critic_for, force_players, player_parts, register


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
    from omegaconf import OmegaConf

    from ..envs import task_from_config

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


def floor_critic_loss(n, b, a):
    q1, q2 = n["cost_critic"], n["disturbance_critic"]
    pi, mu = n["user_actor"], n["adversary_actor"]
    obs, nobs, w = b["obs"], b["next_obs"], b["force"]
    with torch.no_grad():
        pi_n, mu_n = pi.tgt(nobs), mu.tgt(nobs)
        y1 = b["cost"] + a.gamma * (1.0 - b["terminated"]) * q1.tgt(nobs, pi_n, mu_n).squeeze(-1)
        y2 = b["disturbance_cost"] + a.gamma * (1.0 - b["terminated"]) * q2.tgt(
            nobs, mu_n).squeeze(-1)
    return (half_mse(q1(obs, b["action"], w).squeeze(-1), y1)
            + half_mse(q2(obs, w).squeeze(-1), y2))


def floor_actor_loss(n, b, a):
    q1, q2 = n["cost_critic"], n["disturbance_critic"]
    pi, mu = n["user_actor"], n["adversary_actor"]
    obs = b["obs"]
    with torch.no_grad():  # normalisers at the buffer actions, after the critic step
        m1 = q1(obs, b["action"], b["force"]).mean()
        m2 = q2(obs, b["force"]).mean()
        scale = a.floor / (1 - a.gamma)
        d1 = torch.maximum(m1, scale * b["cost"].mean()) + a.eps
        d2 = torch.maximum(m2, scale * b["disturbance_cost"].mean()) + a.eps
    pi_s, mu_s = pi(obs), mu(obs)
    # one pass of Q1, μ through a gradient reversal (FractionalMinimaxLoss._one_pass)
    q1_over_d1 = q1.frozen(obs, pi_s, 2 * mu_s.detach() - mu_s) / d1
    objective = q1_over_d1.detach() - q2.frozen(obs, mu_s) / d2
    return q1_over_d1.mean() - objective.mean()


ALGORITHM = register(Algorithm("mmddpg", build, MMDDPGConfig, uses_force=True, label="MMDDPG",
                               proposed=True, floor=Floor(floor_critic_loss, floor_actor_loss)))
