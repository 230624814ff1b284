"""TD3 on cost (Fujimoto et al. 2018, "Addressing Function Approximation Error in
Actor-Critic Methods"), the cost-minimising form.

Twin critics ``Q1(s,a)``, ``Q2(s,a)`` learn one target from the target actor with smoothed
actions: ``ã' = clip(π'(s') + clip(σ·ε, −c, c)·h, low, high)``, ``ε ~ N(0, I)``, with ``h``
the action half-range (``σ``, ``c`` in units of the bound, as Fujimoto et al.'s
``policy_noise·max_action``), and

    y = c + γ(1−term)·max(Q1'(s', ã'), Q2'(s', ã')).

Costs are minimised, so the pessimistic (overestimation-fighting) choice of the two targets
is the *max*, where reward-maximising TD3 takes the min. The user minimises
``mean Q1(s, π(s))`` through the frozen first critic. The actor step and the target updates
are delayed (every ``policy_delay`` critic steps); that schedule belongs to the algorithm
(:mod:`mmddpg_rl.algorithms.td3`), not to this loss.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule

from ..errors import Rule, check_args
from .common import CostLoss, half_mse


class TD3CostLoss(CostLoss):
    """Twin-critic, target-smoothed deterministic policy gradient that *minimises* cost.

    Losses: ``loss_critic1``, ``loss_critic2`` (½·MSE of each critic at the buffer action to
    the one target ``y``), ``loss_user`` (``mean Q1(s, π(s))``, critic frozen); diagnostics
    ``q1_value``, ``q2_value``, ``target_value``. ``action_low`` / ``action_high`` bound the
    smoothed target action (the user's action space).
    """

    #: what the smoothing's σ and clip may be (in units of the action bound)
    ARGS = {"policy_noise": Rule("a number >= 0", lambda v: v >= 0),
            "noise_clip": Rule("a number >= 0", lambda v: v >= 0)}
    out_keys = ["loss_critic1", "loss_critic2", "loss_user"]
    user_actor: TensorDictModule
    user_actor_params: TensorDictParams
    target_user_actor_params: TensorDictParams
    critic1: TensorDictModule
    critic1_params: TensorDictParams
    target_critic1_params: TensorDictParams
    critic2: TensorDictModule
    critic2_params: TensorDictParams
    target_critic2_params: TensorDictParams

    def __init__(self, actor: TensorDictModule, critic1: TensorDictModule,
                 critic2: TensorDictModule, *, action_low: torch.Tensor,
                 action_high: torch.Tensor, policy_noise: float = 0.2, noise_clip: float = 0.5,
                 gamma: float = 0.99):
        check_args(self.ARGS, {"policy_noise": policy_noise, "noise_clip": noise_clip})
        super().__init__(gamma=gamma)
        self._add_network(actor, "user_actor")
        self._add_network(critic1, "critic1")
        self._add_network(critic2, "critic2")
        self.action_key = actor.out_keys[0]
        self.q1_key, self.q2_key = critic1.out_keys[0], critic2.out_keys[0]
        self.critic_in_keys = list(critic1.in_keys)
        low = torch.as_tensor(action_low, dtype=torch.float32)
        high = torch.as_tensor(action_high, dtype=torch.float32)
        # constants, not state: never in a checkpoint, never stacked per seed
        self.register_buffer("action_low", low, persistent=False)
        self.register_buffer("action_high", high, persistent=False)
        self.register_buffer("half_range", (high - low) / 2, persistent=False)
        self.policy_noise = float(policy_noise)
        self.noise_clip = float(noise_clip)

    def smoothed(self, action: torch.Tensor) -> torch.Tensor:
        """``clip(action + clip(σ·ε, −c, c)·h, low, high)``, a fresh ``ε`` per element."""
        noise = (torch.randn_like(action) * self.policy_noise).clamp(-self.noise_clip,
                                                                       self.noise_clip)
        return torch.maximum(torch.minimum(action + noise * self.half_range, self.action_high),
                             self.action_low)

    def critic_losses(self, batch: TensorDictBase,
                      params: TensorDictBase | None = None) -> dict:
        with torch.no_grad():
            nxt = self.target_actions(batch, params, "user_actor")
            nxt.set(self.action_key, self.smoothed(nxt.get(self.action_key)))
            next_q1 = self.network("critic1", params, nxt, target=True).get(self.q1_key)
            next_q2 = self.network("critic2", params, nxt, target=True).get(self.q2_key)
            y = self.td_target(batch, "cost", torch.maximum(next_q1, next_q2))
        stored = self.state(batch, *self.critic_in_keys)
        q1 = self.network("critic1", params, stored).get(self.q1_key).squeeze(-1)
        q2 = self.network("critic2", params, stored).get(self.q2_key).squeeze(-1)
        return dict(loss_critic1=half_mse(q1, y), loss_critic2=half_mse(q2, y),
                    q1_value=q1.detach().mean(), q2_value=q2.detach().mean(),
                    target_value=y.mean())

    def actor_losses(self, batch: TensorDictBase,
                     params: TensorDictBase | None = None) -> dict:
        pi = self.network("user_actor", params, self.state(batch))
        q = self.network("critic1", params, pi, frozen=True).get(self.q1_key)
        return dict(loss_user=q.mean())
