"""Each algorithm's update in plain PyTorch (no TorchRL, no TensorDict): the speed bench's
reference (``bench/_plain.py``), checked to give its loss's numbers to the bit
(``_plain.check_against_ours``; ``tests/test_algorithms.py``).

Written by hand, not derived from the losses: what it measures is the cost of the same
arithmetic *without* the framework, so it may share nothing with the losses but their
equations. ``critic_loss(nets, b, a)`` and ``actor_loss(nets, b, a)`` return each phase's
summed loss. ``nets`` maps the loss's network names to plain networks (``net(*inputs)``,
``net.tgt(*inputs)`` with the target parameters, ``net.frozen(*inputs)`` with detached
ones); ``b`` holds plain tensors ``obs``, ``next_obs``, ``action``, ``cost``,
``terminated`` (and, with a force, ``force``, ``disturbance_cost``); ``a`` is the
algorithm's config. ``execute(a, user_action, mu, rng)`` gives the executed action (numpy)
when the adversary acts through the user's (``None``: the user's own is executed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import torch

from mmddpg_rl.objectives.common import half_mse


@dataclass(frozen=True)
class PlainUpdate:
    critic_loss: Callable
    actor_loss: Callable
    execute: Callable | None = None


# --------------------------------------------------------------------------- ddpg
def ddpg_critic_loss(n, b, a):
    q, pi = n["critic"], n["user_actor"]
    with torch.no_grad():
        next_q = q.tgt(b["next_obs"], pi.tgt(b["next_obs"])).squeeze(-1)
        y = b["cost"] + a.gamma * (1.0 - b["terminated"]) * next_q
    return half_mse(q(b["obs"], b["action"]).squeeze(-1), y)


def ddpg_actor_loss(n, b, a):
    return n["critic"].frozen(b["obs"], n["user_actor"](b["obs"])).mean()


# --------------------------------------------------------------------------- mmddpg
def mmddpg_critic_loss(n, b, a):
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


def mmddpg_actor_loss(n, b, a):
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


# --------------------------------------------------------------------------- rarl
def rarl_critic_loss(n, b, a):
    q1, q2 = n["user_critic"], n["adversary_critic"]
    pi, mu = n["user_actor"], n["adversary_actor"]
    obs, nobs, not_term = b["obs"], b["next_obs"], 1.0 - b["terminated"]
    with torch.no_grad():
        y1 = b["cost"] + a.gamma * not_term * q1.tgt(nobs, pi.tgt(nobs)).squeeze(-1)
        y2 = b["cost"] + a.gamma * not_term * q2.tgt(nobs, mu.tgt(nobs)).squeeze(-1)
    return (half_mse(q1(obs, b["action"]).squeeze(-1), y1)
            + half_mse(q2(obs, b["force"]).squeeze(-1), y2))


def rarl_actor_loss(n, b, a):
    obs = b["obs"]
    return (n["user_critic"].frozen(obs, n["user_actor"](obs)).mean()
            - n["adversary_critic"].frozen(obs, n["adversary_actor"](obs)).mean())


# --------------------------------------------------------------------------- action_robust
def ar_critic_loss(n, b, a, mode: str):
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


def ar_actor_loss(n, b, a, mode: str):
    q, alpha, obs = n["critic"], a.alpha, b["obs"]
    pi, mu = n["user_actor"](obs), n["adversary_actor"](obs)
    if mode == "nr":
        user_q = q.frozen(obs, (1 - alpha) * pi + alpha * mu.detach())
        adv_q = q.frozen(obs, (1 - alpha) * pi.detach() + alpha * mu)
    else:
        user_q, adv_q = q.frozen(obs, pi), q.frozen(obs, mu)
    return user_q.mean() - adv_q.mean()


def ar_execute(a, user_action, mu, rng, mode: str):
    """What :class:`ActionRobustMixing` executes, on numpy arrays."""
    if mode == "nr":
        return (1 - a.alpha) * user_action + a.alpha * mu
    return mu if rng.random() < a.alpha else user_action


# --------------------------------------------------------------------------- td3
def td3_critic_loss(n, b, a):
    q1, q2, pi = n["critic1"], n["critic2"], n["user_actor"]
    nobs = b["next_obs"]
    with torch.no_grad():
        pi_n = pi.tgt(nobs)
        noise = (torch.randn_like(pi_n) * a.policy_noise).clamp(-a.noise_clip, a.noise_clip)
        bound = pi.scale  # the actor maps onto [loc - scale, loc + scale], the action bounds
        smoothed = torch.maximum(torch.minimum(pi_n + noise * bound, pi.loc + bound),
                                 pi.loc - bound)
        next_q = torch.maximum(q1.tgt(nobs, smoothed), q2.tgt(nobs, smoothed)).squeeze(-1)
        y = b["cost"] + a.gamma * (1.0 - b["terminated"]) * next_q
    return (half_mse(q1(b["obs"], b["action"]).squeeze(-1), y)
            + half_mse(q2(b["obs"], b["action"]).squeeze(-1), y))


def td3_actor_loss(n, b, a):
    return n["critic1"].frozen(b["obs"], n["user_actor"](b["obs"])).mean()


#: algorithm name -> its plain update (an algorithm not listed has no reference here)
PLAIN = {
    "ddpg": PlainUpdate(ddpg_critic_loss, ddpg_actor_loss),
    "mmddpg": PlainUpdate(mmddpg_critic_loss, mmddpg_actor_loss),
    "rarl": PlainUpdate(rarl_critic_loss, rarl_actor_loss),
    **{name: PlainUpdate(partial(ar_critic_loss, mode=mode), partial(ar_actor_loss, mode=mode),
                         partial(ar_execute, mode=mode))
       for name, mode in (("pr_ddpg", "pr"), ("nr_ddpg", "nr"))},
    "td3": PlainUpdate(td3_critic_loss, td3_actor_loss),
}
