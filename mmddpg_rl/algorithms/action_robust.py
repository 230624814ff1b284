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
from ..objectives.common import half_mse
from .base import (Algorithm, Floor, Parts, action_spec, adversary_actor_for, critic_for,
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


def floor_critic_loss(n, b, a, mode: str):
    q, pi, mu, alpha = n["critic"], n["user_actor"], n["adversary_actor"], a.alpha
    nobs = b["next_obs"]
    with torch.no_grad():
        pi_n, mu_n = pi.tgt(nobs), mu.tgt(nobs)
        if mode == "nr":
            next_q = q.tgt(nobs, (1 - alpha) * pi_n + alpha * mu_n)
        else:
            next_q = (1 - alpha) * q.tgt(nobs, pi_n) + alpha * q.tgt(nobs, mu_n)
        y = b["cost"] + a.gamma * (1.0 - b["terminated"]) * next_q.squeeze(-1)
    return half_mse(q(b["obs"], b["action"]).squeeze(-1), y)


def floor_actor_loss(n, b, a, mode: str):
    q, alpha, obs = n["critic"], a.alpha, b["obs"]
    pi, mu = n["user_actor"](obs), n["adversary_actor"](obs)
    if mode == "nr":
        user_q = q.frozen(obs, (1 - alpha) * pi + alpha * mu.detach())
        adv_q = q.frozen(obs, (1 - alpha) * pi.detach() + alpha * mu)
    else:
        user_q, adv_q = q.frozen(obs, pi), q.frozen(obs, mu)
    return user_q.mean() - adv_q.mean()


def floor_execute(a, user_action, mu, rng, mode: str):
    """What :class:`ActionRobustMixing` executes, on numpy arrays."""
    if mode == "nr":
        return (1 - a.alpha) * user_action + a.alpha * mu
    return mu if rng.random() < a.alpha else user_action


def _register(name: str, mode: str, label: str) -> Algorithm:
    floor = Floor(partial(floor_critic_loss, mode=mode), partial(floor_actor_loss, mode=mode),
                  partial(floor_execute, mode=mode))
    return register(Algorithm(name, partial(build, mode=mode), ActionRobustConfig,
                              uses_force=False, label=label, floor=floor))


PR_DDPG = _register("pr_ddpg", "pr", "PR-DDPG")
NR_DDPG = _register("nr_ddpg", "nr", "NR-DDPG")
