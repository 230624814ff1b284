"""Action-robust DDPG baselines, PR-MDP and NR-MDP (Tessler et al. 2019; SPEC §3).

The adversary acts in the user's *action* space (same dimension and bounds), there is no
external force, and one critic ``Q(s, ā)`` learns on the executed action ``ā`` that the
buffer stores at ``("user", "action")``. With mixing weight α:

- NR (noisy robust): ``ā = (1−α)·clip(π(s)+ξ) + α·μ(s)``;
  ``y = c + γ(1−term)·Q'(s', (1−α)π'(s') + αμ'(s'))``; the user minimises
  ``Q(s, (1−α)π(s) + α·sg(μ(s)))``, the adversary maximises ``Q(s, (1−α)·sg(π(s)) + αμ(s))``.
- PR (probabilistic robust): ``ā = μ(s)`` with probability α, else ``clip(π(s)+ξ)``;
  ``y = c + γ(1−term)·[(1−α)Q'(s', π'(s')) + αQ'(s', μ'(s'))]``; the user minimises
  ``Q(s, π(s))``, the adversary maximises ``Q(s, μ(s))``.

Both actors are evaluated at ``s``. (Tessler et al.'s reference code evaluates them at ``s'``
while the critic sees ``s``; SPEC §3 calls that a bug and we do not reproduce it.)

:class:`ActionRobustMixing` is the collection-side half: the last module of the exploration
policy, it turns the user's noisy action and the adversary's action into the executed one.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey

from ..envs import ADVERSARY_ACTION, USER_ACTION
from ..errors import Rule, bad_value, check_args
from .common import TwoPlayerLoss, half_mse

MODES = ("pr", "nr")
# Where the mixing module keeps the user's own (noisy, pre-mix) action, for diagnostics.
USER_POLICY_ACTION = ("user", "policy_action")


#: what the mixing weight may be (the config checks ``algo.alpha`` so)
ARGS = {"alpha": Rule("a number in [0, 1]", lambda v: 0 <= v <= 1)}


def _check(mode: str, alpha: float) -> None:
    if mode not in MODES:
        raise bad_value("mode", mode, f"one of {MODES}")
    check_args(ARGS, {"alpha": alpha})


class ActionRobustLoss(TwoPlayerLoss):
    """PR-/NR-MDP DDPG (``mode``): one critic on the executed action, the user descending and
    the adversary ascending it through the mixing of the two actions (module docstring).

    Losses: ``loss_critic`` (½·MSE to ``y``), ``loss_user``, ``loss_adversary`` (the negated
    adversary objective); diagnostics ``q_value``, ``target_value``, ``adversary_objective``,
    ``adversary_norm``, ``adversary_saturation``.
    """

    ARGS = ARGS  # the mixing weight's rule, shared with ActionRobustMixing
    out_keys = ["loss_critic", "loss_user", "loss_adversary"]
    critic: TensorDictModule
    critic_params: TensorDictParams
    target_critic_params: TensorDictParams

    def __init__(
        self,
        user_actor: TensorDictModule,
        adversary_actor: TensorDictModule,
        critic: TensorDictModule,
        *,
        mode: str,
        alpha: float = 0.1,
        gamma: float = 0.99,
        adversary_bound: float | None = None,
    ):
        _check(mode, alpha)
        if sorted(map(str, critic.in_keys)) != sorted(map(str, ["observation", USER_ACTION])):
            raise ValueError(
                f"the action-robust critic reads ('observation', {USER_ACTION}) (the executed "
                f"action), not {list(critic.in_keys)}"
            )
        super().__init__(user_actor, adversary_actor, gamma=gamma,
                         adversary_bound=adversary_bound)
        self._add_network(critic, "critic")
        self.q_key = critic.out_keys[0]
        self.mode = mode
        self.alpha = float(alpha)

    def _q(self, params: TensorDictBase | None, obs: TensorDictBase, action: torch.Tensor,
           **kwargs) -> torch.Tensor:
        """Q(s, action) with s from ``obs`` (``params``, ``target``, ``frozen`` as in
        ``network``)."""
        td = obs.select("observation").set(USER_ACTION, action)
        return self.network("critic", params, td, **kwargs).get(self.q_key)

    def critic_losses(self, batch: TensorDictBase,
                      params: TensorDictBase | None = None) -> dict:
        alpha = self.alpha
        with torch.no_grad():
            nxt = self.target_actions(batch, params, "user_actor", "adversary_actor")
            pi_n, mu_n = nxt.get(USER_ACTION), nxt.get(ADVERSARY_ACTION)
            if self.mode == "nr":
                next_q = self._q(params, nxt, (1 - alpha) * pi_n + alpha * mu_n, target=True)
            else:
                next_q = ((1 - alpha) * self._q(params, nxt, pi_n, target=True)
                          + alpha * self._q(params, nxt, mu_n, target=True))
            y = self.td_target(batch, "cost", next_q)
        # Critic at the stored (executed) action.
        q = self.network("critic", params, self.state(batch, USER_ACTION)).get(self.q_key)
        q = q.squeeze(-1)
        return dict(loss_critic=half_mse(q, y), q_value=q.detach().mean(), target_value=y.mean())

    def actor_losses(self, batch: TensorDictBase,
                     params: TensorDictBase | None = None) -> dict:
        alpha = self.alpha
        # Both actors at s; each player's term holds the other's action fixed.
        acts = self.network("adversary_actor", params,
                            self.network("user_actor", params, self.state(batch)))
        pi, mu = acts.get(USER_ACTION), acts.get(ADVERSARY_ACTION)
        if self.mode == "nr":
            user_q = self._q(params, acts, (1 - alpha) * pi + alpha * mu.detach(), frozen=True)
            adv_q = self._q(params, acts, (1 - alpha) * pi.detach() + alpha * mu, frozen=True)
        else:
            user_q = self._q(params, acts, pi, frozen=True)
            adv_q = self._q(params, acts, mu, frozen=True)
        return dict(
            loss_user=user_q.mean(),
            loss_adversary=-adv_q.mean(),
            adversary_objective=adv_q.detach().mean(),
            **self.adversary_diagnostics(mu.detach()),
        )


class ActionRobustMixing(TensorDictModuleBase):
    """Overwrites ``("user","action")`` with the action the env executes (SPEC §3).

    Reads the user's noisy, clipped action ``clip(π(s)+ξ)`` at ``("user","action")`` and the
    adversary's ``μ(s)`` at ``("adversary","action")`` (same bounds, no noise); keeps the
    user's action at ``("user","policy_action")`` and writes

    - NR: ``(1−α)·clip(π(s)+ξ) + α·μ(s)``;
    - PR: ``μ(s)`` with probability α, independently per step and env (torch's global RNG,
      so seeded runs repeat), else ``clip(π(s)+ξ)`` unchanged.

    The mixing belongs to the PR/NR-MDP's dynamics, not to exploration, so it applies in
    every exploration mode.
    """

    def __init__(
        self,
        mode: str,
        alpha: float,
        *,
        action_key: NestedKey = USER_ACTION,
        adversary_key: NestedKey = ADVERSARY_ACTION,
        policy_action_key: NestedKey = USER_POLICY_ACTION,
    ):
        super().__init__()
        _check(mode, alpha)
        self.mode = mode
        self.alpha = float(alpha)
        self.action_key = action_key
        self.adversary_key = adversary_key
        self.policy_action_key = policy_action_key
        self.in_keys = [action_key, adversary_key]
        self.out_keys = [action_key, policy_action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict.get(self.action_key)
        mu = tensordict.get(self.adversary_key)
        if self.mode == "nr":
            executed = (1 - self.alpha) * a + self.alpha * mu
        else:
            replace = torch.rand(a.shape[:-1] + (1,), device=a.device) < self.alpha
            executed = torch.where(replace, mu, a)
        tensordict.set(self.policy_action_key, a)
        tensordict.set(self.action_key, executed)
        return tensordict

    def extra_repr(self) -> str:
        return f"mode={self.mode!r}, alpha={self.alpha}"
