"""PR-DDPG and NR-DDPG (Tessler et al. 2019; SPEC §3): the adversary acts in the user's
action space, no external force. One family, two registrations that differ in the mode."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import torch
from omegaconf import MISSING
from tensordict.nn import TensorDictSequential

from ..config import AlgoConfig
from ..envs import ADVERSARY_ACTION, USER_ACTION
from ..errors import check_args, check_number
from ..objectives import ActionRobustLoss, ActionRobustMixing
from ..objectives.action_robust import ARGS, USER_POLICY_ACTION
from .base import (Algorithm, Parts, action_spec, adversary_actor_for, critic_for,
                   every_nth, ou, player_parts, register, user_actor_for)


@dataclass
class ActionRobustConfig(AlgoConfig):
    """The mixing weight and the players' step ratio (values and sources:
    conf/algo/pr_ddpg.yaml, which nr_ddpg.yaml extends)."""

    alpha: float = MISSING  # in [0, 1]
    user_steps_per_adversary_step: int = MISSING  # >= 1

    @classmethod
    def check(cls, a) -> None:
        super().check(a)
        check_args(ARGS, {"alpha": a.alpha}, "algo.")
        check_number("algo.user_steps_per_adversary_step", a.user_steps_per_adversary_step,
                     "an integer > 0", lambda v: v > 0, integer=True)


def build(cfg, env, mode: str) -> Parts:
    a = cfg.algo
    if ADVERSARY_ACTION in env.full_action_spec.keys(True, True):
        raise ValueError(
            f"{a.name} needs an env without a force channel (make_env(..., "
            f"adversary_force=False)): its adversary acts through the user's action"
        )
    user_spec = action_spec(env, USER_ACTION)
    user = user_actor_for(env, a)
    adversary = adversary_actor_for(env, a, user_spec)  # same dim and bounds as the user
    critic = critic_for(env, a, [USER_ACTION], "state_action_value")  # Q(s, executed action)
    bound = float(user_spec.space.high.max())
    loss = ActionRobustLoss(user, adversary, critic, mode=mode, alpha=a.alpha, gamma=a.gamma,
                            adversary_bound=bound)
    # user + OU noise -> adversary (no noise) -> executed action at ("user", "action")
    policy = TensorDictSequential(
        user, ou("user", user_spec, a), adversary, ActionRobustMixing(mode, a.alpha)
    )
    n = int(a.user_steps_per_adversary_step)
    schedule = None  # n = 1: every loss every update
    if n > 1:
        schedule = partial(every_nth, n=n, always=("loss_critic", "loss_user"),
                           sometimes=("loss_adversary",))
    parts = player_parts(loss, a, policy, user, ("critic",), schedule=schedule)
    parts.action_gap = executed_action_gap
    return parts


def executed_action_gap(step) -> torch.Tensor:
    """``‖executed − user's own action‖`` per env: the mixing keeps the user's action at
    ``("user", "policy_action")``."""
    return (step.get(USER_ACTION) - step.get(USER_POLICY_ACTION)).norm(dim=-1)


def _register(name: str, mode: str, label: str) -> Algorithm:
    return register(Algorithm(name, partial(build, mode=mode), ActionRobustConfig,
                              uses_force=False, label=label))


PR_DDPG = _register("pr_ddpg", "pr", "PR-DDPG")
NR_DDPG = _register("nr_ddpg", "nr", "NR-DDPG")
