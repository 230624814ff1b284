"""One gradient step of any algorithm, and what it steps with.

The trainer (``trainer.py``) calls :func:`update` once per update of a lone run or of seeds
trained together; the worst-case protocol's attacker (``evaluation/attack.py``) calls it too,
on RARL's adversary half, so there is one update in the project, not one per caller.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.objectives.utils import ValueEstimators

from .algorithms import Parts
from .objectives import FusedSoftUpdate


def make_optimizer(parts: Parts) -> torch.optim.Optimizer:
    groups = [{"params": p, "lr": lr, "name": g} for g, (p, lr) in parts.groups.items()]
    # fused Adam: one kernel per group instead of a loop over tensors
    return torch.optim.Adam(groups, fused=True)



def learning(parts: Parts, algo):
    """The loss with its TD estimator, the optimiser and the target updater, from the
    algorithm's config ``algo`` (``gamma``, ``tau``)."""
    loss = parts.loss
    loss.make_value_estimator(ValueEstimators.TD0, gamma=algo.gamma)
    return loss, make_optimizer(parts), FusedSoftUpdate(loss, tau=algo.tau)



def _unmatched(parts: Parts, out: dict) -> None:
    """A ``loss_*`` entry that no optimiser group takes is an error, never silently dropped."""
    stray = [k for k in out if k.startswith("loss_") and k not in parts.loss_groups]
    if stray:
        raise RuntimeError(f"{type(parts.loss).__name__} returned {stray}, which no optimiser "
                           f"group takes (the groups take {sorted(parts.loss_groups)})")


def _step(optimizer, out: dict, keys) -> None:
    losses = [out[k] for k in keys if k in out]
    if not losses:
        return
    optimizer.zero_grad(set_to_none=True)
    # seeds trained together: entries are [K]; their sum sends each seed its own gradient
    sum(losses).sum().backward()
    optimizer.step()  # groups whose grads stay None (another phase's) are skipped


def update(parts: Parts, optimizer, updater, batch, index: int, *, seeds: int = 1
           ) -> TensorDict:
    """One gradient step: critics first, then the actors against the updated critics.

    This is the order of the paper's algorithms (and of CleanRL's and SB3's DDPG). Within a
    phase the active ``loss_*`` entries touch disjoint parameters, so one backward serves
    them all. Then every target moves by τ (on the updates ``parts.targets_move`` says:
    every one unless the algorithm delays its targets). ``user_grad_norm`` is the norm of the user's
    gradient as the optimiser received it (per seed when ``seeds`` > 1; NaN on an update
    without a user step): a normaliser that divides by nearly nothing shows up there first.
    """
    active = parts.active_losses(index)
    critic = parts.loss.critic_losses(batch)
    _unmatched(parts, critic)
    _step(optimizer, critic, active)
    actor = parts.loss.actor_losses(batch)
    _unmatched(parts, actor)
    missing = [k for k in active if k not in critic and k not in actor]
    if missing:
        raise RuntimeError(f"update {index}: the schedule steps {missing}, which "
                           f"{type(parts.loss).__name__} did not return")
    _step(optimizer, actor, active)
    grad_norm = user_grad_norm(parts.groups["user"][0] if "user" in parts.groups else [],
                               seeds)  # no user group: an attacker against a frozen user
    if parts.targets_move(index):
        updater.step()
    out = {k: v.detach() for k, v in {**critic, **actor}.items()}
    return TensorDict({**out, "user_grad_norm": grad_norm}, batch_size=[])


def user_grad_norm(params: list[torch.Tensor], seeds: int = 1) -> torch.Tensor:
    """The gradient's 2-norm over ``params``: a scalar, or ``[seeds]`` for stacked seeds."""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.full((seeds,) if seeds > 1 else (), float("nan"))
    if seeds == 1:
        return torch.linalg.vector_norm(torch.stack([g.norm() for g in grads]))
    return torch.stack([g.reshape(seeds, -1).pow(2).sum(-1) for g in grads]).sum(0).sqrt()
