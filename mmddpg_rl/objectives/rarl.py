"""RARL in its DDPG form (SPEC §3 "RARL", the paper's Algorithm 2).

Two independent critics on the *same* cost:

    Q1(s, a):  y1 = c + γ(1−term)·Q1'(s', π'(s')),   the user minimises mean Q1(s, π(s));
    Q2(s, w):  y2 = c + γ(1−term)·Q2'(s', μ'(s')),   the adversary maximises mean Q2(s, μ(s)).

``w`` is the force stored in the buffer at ``("adversary", "action")``. Each actor loss goes
through its own critic with frozen parameters, so no actor loss reaches a critic, and the two
players' losses share no network at all. The adversary's half is
:class:`~.adversary.AdversaryTerms`, which the worst-case attacker trains with alone
(:class:`~.adversary.ForceAdversaryLoss`).
"""

from __future__ import annotations

from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule

from ..envs import USER_ACTION
from .adversary import AdversaryTerms
from .common import TwoPlayerLoss, half_mse


class RARLLoss(AdversaryTerms, TwoPlayerLoss):
    """RARL's two critics on one cost, each player descending (user) or ascending (adversary)
    its own critic (module docstring).

    Losses: ``loss_user_critic``, ``loss_adversary_critic`` (½·MSE to ``y1``, ``y2``),
    ``loss_user`` (``mean Q1(s, π(s))``), ``loss_adversary`` (``−mean Q2(s, μ(s))``);
    diagnostics the critics' values and targets, ``adversary_norm``, ``adversary_saturation``.
    """

    out_keys = ["loss_user_critic", "loss_adversary_critic", "loss_user", "loss_adversary"]
    user_critic: TensorDictModule
    user_critic_params: TensorDictParams
    target_user_critic_params: TensorDictParams
    adversary_critic: TensorDictModule
    adversary_critic_params: TensorDictParams
    target_adversary_critic_params: TensorDictParams

    def __init__(
        self,
        user_actor: TensorDictModule,
        adversary_actor: TensorDictModule,
        user_critic: TensorDictModule,
        adversary_critic: TensorDictModule,
        *,
        gamma: float = 0.99,
        adversary_bound: float | None = None,
    ):
        super().__init__(user_actor, adversary_actor, gamma=gamma,
                         adversary_bound=adversary_bound)
        self._add_network(user_critic, "user_critic")
        self._add_network(adversary_critic, "adversary_critic")
        self.q1_key = user_critic.out_keys[0]
        self.adversary_q_key = adversary_critic.out_keys[0]

    def critic_losses(self, batch: TensorDictBase,
                      params: TensorDictBase | None = None) -> dict:
        y1, y2 = self.critic_targets(batch, params, ("user_critic", self.q1_key, "cost"),
                                     ("adversary_critic", self.adversary_q_key, "cost"))

        # Critics at the buffer actions: Q1(s, a), Q2(s, w).
        q1 = self.network("user_critic", params, self.state(batch, USER_ACTION)).get(self.q1_key)
        q1 = q1.squeeze(-1)
        adversary = self.adversary_critic_terms(batch, params, y2)
        return dict(
            loss_user_critic=half_mse(q1, y1),
            loss_adversary_critic=adversary.pop("loss_adversary_critic"),
            user_q_value=q1.detach().mean(),
            user_target_value=y1.mean(),
            **adversary,
        )

    def actor_losses(self, batch: TensorDictBase,
                     params: TensorDictBase | None = None) -> dict:
        # Each player through its own critic, critic parameters frozen.
        pi = self.network("user_actor", params, self.state(batch))
        q1_pi = self.network("user_critic", params, pi, frozen=True).get(self.q1_key)
        return dict(loss_user=q1_pi.mean(), **self.adversary_actor_terms(batch, params))
