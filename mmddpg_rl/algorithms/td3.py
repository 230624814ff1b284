"""TD3 on cost (Fujimoto et al. 2018): twin critics with the max of their targets, target
policy smoothing, delayed actor and target updates. An optional baseline, not one of the
paper's algorithms; the user alone, no adversary."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

from omegaconf import MISSING

from ..config import AlgoConfig
from ..envs import USER_ACTION
from ..errors import check_args, check_number
from ..objectives import TD3CostLoss
from .base import (Algorithm, Parts, action_spec, critic_for, player_parts, register,
                   user_actor_for, user_policy)


@dataclass
class TD3Config(AlgoConfig):
    """Target smoothing and the delay (values and sources: conf/algo/td3.yaml)."""

    name: str = "td3"
    policy_noise: float = MISSING  # σ of the target smoothing, in units of the action bound
    noise_clip: float = MISSING  # its clip c, in units of the action bound
    policy_delay: int = MISSING  # critic steps per actor step (and per target update)

    @classmethod
    def check(cls, a) -> None:
        super().check(a)
        check_args(TD3CostLoss.ARGS, {"policy_noise": a.policy_noise,
                                      "noise_clip": a.noise_clip}, "algo.")
        check_number("algo.policy_delay", a.policy_delay, "an integer > 0", lambda v: v > 0,
                     integer=True)


def delayed(update: int, *, delay: int) -> bool:
    """Fujimoto et al.'s ``total_it % policy_freq == 0`` with ``total_it`` counted from 1:
    the actor steps and the targets move after every ``delay``-th critic step."""
    return (update + 1) % delay == 0


def actor_schedule(update: int, *, delay: int) -> tuple[str, ...]:
    critics = ("loss_critic1", "loss_critic2")
    return critics + ("loss_user",) if delayed(update, delay=delay) else critics


def build(cfg, env) -> Parts:
    a = cfg.algo
    spec = action_spec(env, USER_ACTION)
    actor = user_actor_for(env, a)
    q1 = critic_for(env, a, [USER_ACTION], "cost_value_1")
    q2 = critic_for(env, a, [USER_ACTION], "cost_value_2")
    loss = TD3CostLoss(actor, q1, q2, action_low=spec.space.low, action_high=spec.space.high,
                       policy_noise=a.policy_noise, noise_clip=a.noise_clip, gamma=a.gamma)
    parts = player_parts(loss, a, user_policy(env, a, actor), actor, ("critic1", "critic2"),
                         adversary=False)
    d = int(a.policy_delay)
    if d > 1:
        parts.schedule = partial(actor_schedule, delay=d)
        parts.target_schedule = partial(delayed, delay=d)
    return parts


ALGORITHM = register(Algorithm("td3", build, TD3Config, uses_force=False, label="TD3",
                               paper=False))
