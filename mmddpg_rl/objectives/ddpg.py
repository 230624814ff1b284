"""DDPG on cost (SPEC §3): y = c + γ(1−term)·Q'(s', π'(s')); the user minimises Q(s, π(s))."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule

from .common import CostLoss, half_mse


class DDPGCostLoss(CostLoss):
    """Deterministic policy gradient that *minimises* cost, with target actor and critic.

    TorchRL's ``DDPGLoss`` maximises reward and has no target actor by default; this one
    keeps the project's cost convention and always bootstraps through π'.

    Losses: ``loss_critic`` (½·MSE to ``y``, trains the critic), ``loss_user``
    (``mean Q(s, π(s))`` with the critic frozen, trains the actor); diagnostics ``q_value``,
    ``target_value``.
    """

    out_keys = ["loss_critic", "loss_user"]
    user_actor: TensorDictModule
    critic: TensorDictModule
    user_actor_params: TensorDictParams
    critic_params: TensorDictParams
    target_user_actor_params: TensorDictParams
    target_critic_params: TensorDictParams

    def __init__(self, actor: TensorDictModule, critic: TensorDictModule, *, gamma: float = 0.99):
        super().__init__(gamma=gamma)
        self._add_network(actor, "user_actor")
        self._add_network(critic, "critic")
        self.q_key = critic.out_keys[0]
        self.critic_in_keys = list(critic.in_keys)

    def critic_losses(self, batch: TensorDictBase,
                      params: TensorDictBase | None = None) -> dict:
        with torch.no_grad():
            nxt = self.target_actions(batch, params, "user_actor")
            next_q = self.network("critic", params, nxt, target=True).get(self.q_key)
            y = self.td_target(batch, "cost", next_q)
        q = self.network("critic", params, self.state(batch, *self.critic_in_keys))
        q = q.get(self.q_key).squeeze(-1)
        return dict(loss_critic=half_mse(q, y), q_value=q.detach().mean(), target_value=y.mean())

    def actor_losses(self, batch: TensorDictBase,
                     params: TensorDictBase | None = None) -> dict:
        pi = self.network("user_actor", params, self.state(batch))
        q = self.network("critic", params, pi, frozen=True).get(self.q_key)
        return dict(loss_user=q.mean())
