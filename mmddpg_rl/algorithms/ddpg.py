"""DDPG on cost, no adversary (SPEC §3): the paper's non-robust baseline."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import AlgoConfig
from ..envs import USER_ACTION
from ..objectives import DDPGCostLoss
from .base import (Algorithm, Parts, critic_for, player_parts, register, user_actor_for,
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


ALGORITHM = register(Algorithm("ddpg", build, DDPGConfig, uses_force=False, label="DDPG"))
