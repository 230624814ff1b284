"""RARL's adversary half (SPEC §3 "RARL"): a force adversary that learns to raise the cost.

    Q2(s, w):  y2 = c + γ(1−term)·Q2'(s', μ'(s')),   the adversary maximises mean Q2(s, μ(s)).

:class:`AdversaryTerms` is that half, written once: RARL's loss (:mod:`.rarl`) uses it beside
its user half, and :class:`ForceAdversaryLoss` is it alone, for an adversary trained
against a *frozen* user, which is how the worst-case protocol trains its attacker
(``evaluation/attack.py``): the user policy only acts in the env, so nothing of it is in the
loss (Q2 reads the state and the force; its target needs μ' only).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule

from ..envs import ADVERSARY_ACTION
from .common import CostLoss, adversary_diagnostics, half_mse


class AdversaryTerms:
    """The adversary's two terms, for a :class:`CostLoss` with the networks
    ``adversary_actor`` (μ) and ``adversary_critic`` (Q2, output key ``adversary_q_key``)
    and an ``adversary_bound`` (or None)."""

    adversary_q_key: str
    adversary_bound: float | None

    def adversary_critic_terms(self, batch: TensorDictBase, params: TensorDictBase | None,
                               y2: torch.Tensor) -> dict:
        """½·MSE of Q2 at the buffer's force ``w`` to ``y2``, and its diagnostics."""
        q2 = self.network("adversary_critic", params, self.state(batch, ADVERSARY_ACTION)).get(
            self.adversary_q_key
        ).squeeze(-1)
        return dict(loss_adversary_critic=half_mse(q2, y2),
                    adversary_q_value=q2.detach().mean(), adversary_target_value=y2.mean())

    def adversary_actor_terms(self, batch: TensorDictBase,
                              params: TensorDictBase | None) -> dict:
        """``−mean Q2(s, μ(s))`` through Q2 with its parameters frozen, and diagnostics."""
        mu = self.network("adversary_actor", params, self.state(batch))
        q2_mu = self.network("adversary_critic", params, mu, frozen=True).get(
            self.adversary_q_key)
        return dict(loss_adversary=-q2_mu.mean(),
                    **adversary_diagnostics(mu.get(ADVERSARY_ACTION).detach(),
                                            self.adversary_bound))


class ForceAdversaryLoss(AdversaryTerms, CostLoss):
    """RARL's adversary half alone, against a user that does not learn (module docstring).

    Losses: ``loss_adversary_critic`` (½·MSE to ``y2``), ``loss_adversary``
    (``−mean Q2(s, μ(s))``); diagnostics ``adversary_q_value``, ``adversary_target_value``,
    ``adversary_norm``, ``adversary_saturation``.
    """

    out_keys = ["loss_adversary_critic", "loss_adversary"]
    adversary_actor: TensorDictModule
    adversary_actor_params: TensorDictParams
    target_adversary_actor_params: TensorDictParams
    adversary_critic: TensorDictModule
    adversary_critic_params: TensorDictParams
    target_adversary_critic_params: TensorDictParams

    def __init__(self, adversary_actor: TensorDictModule, adversary_critic: TensorDictModule,
                 *, gamma: float = 0.99, adversary_bound: float | None = None):
        super().__init__(gamma=gamma)
        self._add_network(adversary_actor, "adversary_actor")
        self._add_network(adversary_critic, "adversary_critic")
        self.adversary_bound = adversary_bound
        self.adversary_q_key = adversary_critic.out_keys[0]

    def critic_losses(self, batch: TensorDictBase,
                      params: TensorDictBase | None = None) -> dict:
        with torch.no_grad():
            nxt = self.target_actions(batch, params, "adversary_actor")
            q_next = self.network("adversary_critic", params, nxt, target=True).get(
                self.adversary_q_key)
            y2 = self.td_target(batch, "cost", q_next)
        return self.adversary_critic_terms(batch, params, y2)

    def actor_losses(self, batch: TensorDictBase,
                     params: TensorDictBase | None = None) -> dict:
        return self.adversary_actor_terms(batch, params)
