"""PR-DDPG and NR-DDPG (Tessler et al. 2019; SPEC §3): the adversary acts in the user's
action space, no external force. One family, two registrations that differ in the mode."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

from omegaconf import MISSING

from ..config import AlgoConfig, check_number
from ..envs import ADVERSARY_ACTION, USER_ACTION
from ..objectives import ActionRobustLoss, ActionRobustMixing
from .base import (Algorithm, Parts, action_spec, adversary_actor_for, critic_for, every_nth, ou,
                   player_parts, register, user_actor_for)
from tensordict.nn import TensorDictSequential


@dataclass
class ActionRobustConfig(AlgoConfig):
    """The mixing weight and the players' step ratio (values and sources:
    conf/algo/pr_ddpg.yaml, which nr_ddpg.yaml extends)."""

    alpha: float = MISSING  # in [0, 1]
    user_steps_per_adversary_step: int = MISSING  # >= 1

    @classmethod
    def check(cls, a) -> None:
        super().check(a)
        check_number("algo.alpha", a.alpha, "a number in [0, 1]", lambda v: 0 <= v <= 1)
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
    return player_parts(loss, a, policy, user, ("critic",), schedule=schedule)


PR_DDPG = register(Algorithm("pr_ddpg", partial(build, mode="pr"), ActionRobustConfig,
                             uses_force=False, label="PR-DDPG"))
NR_DDPG = register(Algorithm("nr_ddpg", partial(build, mode="nr"), ActionRobustConfig,
                             uses_force=False, label="NR-DDPG"))
