"""DDPG on cost, no adversary (SPEC §3): the paper's non-robust baseline."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..config import AlgoConfig
from ..envs import USER_ACTION
from ..objectives import DDPGCostLoss
from ..objectives.common import half_mse
from .base import (Algorithm, Floor, Parts, critic_for, player_parts, register, user_actor_for,
                   user_policy)


@dataclass
class DDPGConfig(AlgoConfig):
    """DDPG has no settings of its own beyond the shared ones."""

    name: str = "ddpg"


def build(cfg, env) -> Parts:
    a = cfg.algo
    actor = user_actor_for(env, a)
    critic = critic_for(env, a, [USER_ACTION], "state_action_value")
    loss = DDPGCostLoss(actor, critic, gamma=a.gamma)
    return player_parts(loss, a, user_policy(env, a, actor), actor, ("critic",), adversary=False)


def floor_critic_loss(n, b, a):
    q, pi = n["critic"], n["user_actor"]
    with torch.no_grad():
        next_q = q.tgt(b["next_obs"], pi.tgt(b["next_obs"])).squeeze(-1)
        y = b["cost"] + a.gamma * (1.0 - b["terminated"]) * next_q
    return half_mse(q(b["obs"], b["action"]).squeeze(-1), y)


def floor_actor_loss(n, b, a):
    return n["critic"].frozen(b["obs"], n["user_actor"](b["obs"])).mean()


ALGORITHM = register(Algorithm("ddpg", build, DDPGConfig, uses_force=False, label="DDPG",
                               floor=Floor(floor_critic_loss, floor_actor_loss)))
