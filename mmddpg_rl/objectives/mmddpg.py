"""MMDDPG's fractional minimax loss (SPEC §3 "MMDDPG").

Critics: Q1(s,a,w) on cost, Q2(s,w) on squared disturbance. The players share one objective

    L(θ, φ) = mean_B [ Q1(s, π(s), μ(s)) / D1 − Q2(s, μ(s)) / D2 ],   D = max(M, δ) + ε,

with M1, M2 the detached batch means of Q1, Q2 at the *buffer* actions. The user descends it
in θ, the adversary ascends it in φ. Each player's term holds the other's action fixed and no
actor loss reaches a critic's parameters.

δ is the normaliser's floor: 0 by default (``D = max(M, 0) + ε``, SPEC §3), or, with
``floor = ρ > 0``, ``δ = ρ · mean_B(stage value) / (1 − γ)``, the batch's own return scale
(``c`` for D1, ``‖w‖²`` for D2). A young critic whose batch mean is near zero or negative
then cannot divide the players' gradients by ε: a critic value below ρ times what the
batch's stage values say it should be is not trusted as a scale (docs/design.md).

One pass. The adversary's actor reads the observation only, so both players' gradients come
from one evaluation of Q1 at ``(s, π(s), μ(s))``: μ enters it through a gradient reversal,
``2·sg(μ) − μ``, which is μ to the bit (``2x`` and ``2x − x`` are exact in floating point)
and hands back the negated gradient. ``loss_user = mean Q1/D1`` then carries the user's
descent of Q1/D1 in θ *and* the adversary's ascent of it in φ; ``loss_adversary`` (its value
``−mean(Q1/D1 − Q2/D2)``, Q1 detached in it) adds φ's share of ``+mean Q2/D2``. Their sum,
which the trainer always steps as one, gives θ ``∂/∂θ mean Q1(s,π,sg μ)/D1`` and φ
``−∂/∂φ mean[Q1(s,sg π,μ)/D1 − Q2(s,μ)/D2]``: the gradients of SPEC §3's two held-fixed
terms, without the second Q1 forward and backward. The two entries are therefore coupled
(:attr:`FractionalMinimaxLoss.coupled`); ``one_pass = False`` evaluates Q1 once per player,
each entry reaching its own player only (the reference in tests and bench/one_pass_speed.py).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule

from ..envs import ADVERSARY_ACTION, USER_ACTION
from ..errors import Rule, bad_value, check_args
from .common import TwoPlayerLoss, half_mse


class FractionalMinimaxLoss(TwoPlayerLoss):
    """MMDDPG's two critics and the players' shared fractional objective (module docstring).

    Losses: ``loss_cost_critic`` and ``loss_disturbance_critic`` (½·MSE to ``y1``, ``y2`` at
    the buffer actions), ``loss_user`` (value ``mean Q1(s, π(s), μ(s)) / D1``, descended),
    ``loss_adversary`` (value minus the objective, so descending it ascends the objective);
    diagnostics ``M1``, ``M2``, ``M*_nonpositive``, ``M*_floored`` (with a floor),
    ``objective``, ``adversary_norm``, ``adversary_saturation``. The two players' entries
    give each player its own gradient only summed (module docstring, "One pass").
    """

    #: one evaluation of Q1 for both players (module docstring); False: one per player
    one_pass: bool = True

    #: what ``eps`` and ``floor`` may be (the config checks ``algo.eps``, ``algo.floor`` so)
    ARGS = {"eps": Rule("a finite number > 0", lambda v: v > 0),
            "floor": Rule("a number >= 0 (0 = no floor)", lambda v: v >= 0)}
    #: how D1 is made from the batch mean M1 (SPEC §3 is "clamp")
    DENOMINATORS = ("clamp", "abs")
    out_keys = ["loss_cost_critic", "loss_disturbance_critic", "loss_user", "loss_adversary"]
    cost_streams = ("cost", "disturbance_cost")
    cost_critic: TensorDictModule
    cost_critic_params: TensorDictParams
    target_cost_critic_params: TensorDictParams
    disturbance_critic: TensorDictModule
    disturbance_critic_params: TensorDictParams
    target_disturbance_critic_params: TensorDictParams

    def __init__(
        self,
        user_actor: TensorDictModule,
        adversary_actor: TensorDictModule,
        cost_critic: TensorDictModule,
        disturbance_critic: TensorDictModule,
        *,
        eps: float = 1e-6,
        floor: float = 0.0,
        denominator: str = "clamp",
        gamma: float = 0.99,
        adversary_bound: float | None = None,
    ):
        check_args(self.ARGS, {"eps": eps, "floor": floor})
        if denominator not in self.DENOMINATORS:
            raise bad_value("denominator", denominator, f"one of {list(self.DENOMINATORS)}")
        super().__init__(user_actor, adversary_actor, gamma=gamma,
                         adversary_bound=adversary_bound)
        self._add_network(cost_critic, "cost_critic")
        self._add_network(disturbance_critic, "disturbance_critic")
        self.q1_key = cost_critic.out_keys[0]
        self.q2_key = disturbance_critic.out_keys[0]
        self.eps = eps
        self.floor = floor
        self.denominator = denominator

    def _at_buffer_actions(self, batch: TensorDictBase, params: TensorDictBase | None):
        stored = self.state(batch, USER_ACTION, ADVERSARY_ACTION)
        q1 = self.network("cost_critic", params, stored).get(self.q1_key).squeeze(-1)
        q2 = self.network("disturbance_critic", params, stored).get(self.q2_key).squeeze(-1)
        return q1, q2

    def critic_losses(self, batch: TensorDictBase,
                      params: TensorDictBase | None = None) -> dict:
        y1, y2 = self.critic_targets(batch, params, ("cost_critic", self.q1_key, "cost"),
                                     ("disturbance_critic", self.q2_key, "disturbance_cost"))
        q1, q2 = self._at_buffer_actions(batch, params)  # critics at the buffer actions (a, w)
        return dict(loss_cost_critic=half_mse(q1, y1), loss_disturbance_critic=half_mse(q2, y2))

    def actor_losses(self, batch: TensorDictBase,
                     params: TensorDictBase | None = None) -> dict:
        with torch.no_grad():  # normalisers: batch means at the buffer actions, detached
            q1, q2 = self._at_buffer_actions(batch, params)
            m1, m2 = q1.mean(), q2.mean()
            if self.floor:
                scale = self.floor / (1 - self.gamma)
                nxt = batch.get("next")
                delta1 = scale * nxt.get("cost").mean()
                delta2 = scale * nxt.get("disturbance_cost").mean()
                d1 = torch.maximum(m1, delta1) + self.eps
                d2 = torch.maximum(m2, delta2) + self.eps
                floored = dict(M1_floored=(m1 < delta1).float(), M2_floored=(m2 < delta2).float())
            elif self.denominator == "abs":
                # costs that are mostly negative (locomotion: cost = −reward < 0): the batch
                # mean's size is the scale, and dividing by it keeps the sign of Q1
                d1 = m1.abs() + self.eps
                d2 = m2.clamp_min(0) + self.eps  # ‖w‖² ≥ 0: Q2's mean is never negative
                floored = {}
            else:
                d1 = m1.clamp_min(0) + self.eps
                d2 = m2.clamp_min(0) + self.eps
                floored = {}

        # Fresh actions of both players at s.
        acts = self.network("adversary_actor", params,
                            self.network("user_actor", params, self.state(batch)))
        mu = acts.get(ADVERSARY_ACTION)
        terms = self._one_pass if self.one_pass else self._two_pass
        loss_user, loss_adversary, objective = terms(acts, d1, d2, params)
        return dict(
            loss_user=loss_user,
            loss_adversary=loss_adversary,
            M1=m1,
            M2=m2,
            M1_nonpositive=(m1 <= 0).float(),
            M2_nonpositive=(m2 <= 0).float(),
            **floored,
            objective=objective.detach().mean(),
            **self.adversary_diagnostics(mu.detach()),
        )

    @property
    def coupled(self) -> tuple[str, ...]:
        """The entries whose gradients are right only summed: one pass couples the players'."""
        return ("loss_user", "loss_adversary") if self.one_pass else ()

    def _one_pass(self, acts, d1, d2, params):
        """Both players' terms from one evaluation of Q1 (module docstring, "One pass")."""
        mu = acts.get(ADVERSARY_ACTION)
        reversed_mu = 2 * mu.detach() - mu  # μ to the bit; its gradient comes back negated
        q1_td = acts.select("observation", USER_ACTION).set(ADVERSARY_ACTION, reversed_mu)
        q1 = self.network("cost_critic", params, q1_td, frozen=True).get(self.q1_key)
        q2_td = acts.select("observation", ADVERSARY_ACTION)
        q2 = self.network("disturbance_critic", params, q2_td, frozen=True).get(self.q2_key)
        q1_over_d1 = q1 / d1
        objective = q1_over_d1.detach() - q2 / d2  # the value: Q1/D1 − Q2/D2
        return q1_over_d1.mean(), -objective.mean(), objective

    def _two_pass(self, acts, d1, d2, params):
        """The players' terms with Q1 evaluated once per player (``one_pass = False``): each
        entry sends gradient to its own player only. The reference the one-pass terms are
        checked against (tests/test_one_pass.py) and timed against (bench/one_pass_speed.py)."""
        pi, mu = acts.get(USER_ACTION), acts.get(ADVERSARY_ACTION)
        # User's term: descend Q1(s, π(s), sg μ(s)) / D1 in θ.
        user_td = acts.select("observation").set(USER_ACTION, pi).set(ADVERSARY_ACTION, mu.detach())
        q1_user = self.network("cost_critic", params, user_td, frozen=True).get(self.q1_key)
        # Adversary's term: ascend Q1(s, sg π(s), μ(s))/D1 − Q2(s, μ(s))/D2 in φ.
        adv_td = acts.select("observation").set(USER_ACTION, pi.detach()).set(ADVERSARY_ACTION, mu)
        q1_adv = self.network("cost_critic", params, adv_td, frozen=True).get(self.q1_key)
        q2_adv = self.network("disturbance_critic", params, adv_td, frozen=True).get(self.q2_key)
        objective = q1_adv / d1 - q2_adv / d2
        return (q1_user / d1).mean(), -objective.mean(), objective
