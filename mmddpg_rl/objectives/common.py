"""Machinery shared by the cost-minimising losses.

Every loss here minimises cost for the user (and maximises it for an adversary), holds each
network as functional parameters with a target copy (``convert_to_functional``, so one
``SoftUpdate`` finds them all), and bootstraps every cost stream through a TorchRL value
estimator (TD0 by default, swappable with ``make_value_estimator``) that masks by
``terminated`` only, so time-limit truncation keeps bootstrapping.

Each loss has two phases, as in the paper's algorithms (and CleanRL's and SB3's DDPG):
``critic_losses(batch)`` and ``actor_losses(batch)``; the trainer steps the critics first
and then the actors against the *updated* critics. ``forward`` returns both phases computed
with the current parameters. Every ``loss_*`` entry sends gradient only to its own player's
or critic's parameters, so the entries of one phase can be summed for one backward pass;
a loss whose entries are right only as a sum lists them in ``coupled`` (MMDDPG's one-pass
actor phase), and they are then stepped together or not at all.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value import TD0Estimator, TD1Estimator, TDLambdaEstimator

from ..models import fast_forward, run_with

_ESTIMATORS = {
    ValueEstimators.TD0: TD0Estimator,
    ValueEstimators.TD1: TD1Estimator,
    ValueEstimators.TDLambda: TDLambdaEstimator,
}


class CostLoss(LossModule):
    """Base class: functional networks with targets, one TD estimator per cost stream.

    Subclasses list the ``("next", stream)`` entries they bootstrap in ``cost_streams`` and
    their ``loss_*`` entries (each trains one optimiser group) in ``out_keys``; any other
    entry they return is a diagnostic.
    """

    out_keys: list[str] = []
    #: ``loss_*`` entries whose gradients are each group's own only summed (none here)
    coupled: tuple[str, ...] = ()

    default_value_estimator = ValueEstimators.TD0
    cost_streams: tuple[str, ...] = ("cost",)

    def __init__(self, *, gamma: float = 0.99):
        super().__init__()
        self.gamma = gamma
        self.__dict__["_estimators"] = {}
        self.__dict__["_frozen"] = {}
        self.__dict__["_forwards"] = {}  # name -> the network's functional forward (or None)

    # ----------------------------------------------------------- networks
    def _add_network(self, module: TensorDictModule, name: str) -> None:
        self.convert_to_functional(module, name, create_target_params=True)
        self._forwards[name] = fast_forward(module)

    def network(self, name: str, params: TensorDictBase | None, td: TensorDictBase, *,
                target: bool = False, frozen: bool = False):
        """Run network ``name`` on ``td`` with its live, target or gradient-free parameters.

        ``params``: ``None`` for the module's own parameter sets, else a TensorDict holding
        them under the same names (``<name>_params``, ``target_<name>_params``): the seed
        batch passes one seed's slice of its stacked parameters, under ``torch.vmap``.
        ``frozen`` detaches the parameters: gradients still flow to the *inputs* (an actor's
        output), never into this network.
        """
        key = f"target_{name}_params" if target else f"{name}_params"
        if params is not None:
            p = params.get(key)
            if frozen:
                p = p.detach()
        elif frozen:
            p = self._frozen_params(name)
        else:
            p = getattr(self, key)
        return run_with(getattr(self, name), self._forwards[name], p, td)

    @property
    def networks(self) -> tuple[str, ...]:
        """The networks' names, in the order they were added; each has the parameter sets
        ``<name>_params`` and ``target_<name>_params``."""
        return tuple(self._forwards)

    def parameter_sets(self) -> dict[str, TensorDictParams]:
        """Every functional parameter set of the loss, live and target, by attribute name."""
        return {key: getattr(self, key) for name in self.networks
                for key in (f"{name}_params", f"target_{name}_params")}

    def _frozen_params(self, name: str) -> TensorDictBase:
        # detached views share storage with the live parameters, so one per network stays
        # valid across optimiser steps (TorchRL's own losses cache them the same way); a
        # parameter set replaced since (the seed batch stacks new ones in) gets a new view
        live = getattr(self, f"{name}_params")
        cached = self._frozen.get(name)
        if cached is None or cached[0] is not live:
            cached = self._frozen[name] = (live, live.detach())
        return cached[1]

    def _apply(self, *args, **kwargs):
        self._frozen.clear()  # moved/cast parameters invalidate the cached detached views
        return super()._apply(*args, **kwargs)

    # ----------------------------------------------------------- value targets
    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        value_type, hp = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is None:
            return self
        if value_type not in _ESTIMATORS:
            raise NotImplementedError(
                f"{type(self).__name__} supports {sorted(v.name for v in _ESTIMATORS)}, "
                f"not {value_type}"
            )
        hp.pop("device", None)
        self.gamma = float(hp.get("gamma", self.gamma))
        estimators = {}
        for stream in self.cost_streams:
            est = _ESTIMATORS[value_type](value_network=None, **hp)
            est.set_keys(reward=stream, done="done", terminated="terminated")
            estimators[stream] = est
        self.__dict__["_estimators"] = estimators
        self._value_estimator = estimators[self.cost_streams[0]]
        return self

    def td_target(self, batch: TensorDictBase, stream: str, next_value: torch.Tensor):
        """``y = stream + γ(1 − terminated)·next_value`` through the stream's estimator."""
        if not self._estimators:
            self._default_value_estimator()
        est = self._estimators[stream]
        return est.value_estimate(batch, next_value=next_value).squeeze(-1)

    @staticmethod
    def next_state(batch: TensorDictBase) -> TensorDictBase:
        return batch.get("next").select("observation").copy()

    def target_actions(self, batch: TensorDictBase, params: TensorDictBase | None,
                       *actors: str) -> TensorDictBase:
        """s' with the target actors' actions written in (call under ``no_grad``)."""
        nxt = self.next_state(batch)
        for name in actors:
            nxt = self.network(name, params, nxt, target=True)
        return nxt

    @staticmethod
    def state(batch: TensorDictBase, *keys) -> TensorDictBase:
        return batch.select("observation", *keys).detach().copy()

    def _output(self, **entries) -> TensorDict:
        return TensorDict(entries, batch_size=[])

    # ----------------------------------------------------------- the two phases
    def critic_losses(self, batch: TensorDictBase,
                      params: TensorDictBase | None = None) -> dict:
        raise NotImplementedError

    def actor_losses(self, batch: TensorDictBase,
                     params: TensorDictBase | None = None) -> dict:
        raise NotImplementedError

    def forward(self, batch: TensorDictBase) -> TensorDict:
        return self._output(**self.critic_losses(batch), **self.actor_losses(batch))


class TwoPlayerLoss(CostLoss):
    """A cost loss with a user actor and an adversary actor (both with targets)."""

    user_actor: TensorDictModule
    user_actor_params: TensorDictParams
    target_user_actor_params: TensorDictParams
    adversary_actor: TensorDictModule
    adversary_actor_params: TensorDictParams
    target_adversary_actor_params: TensorDictParams

    def __init__(self, user_actor: TensorDictModule, adversary_actor: TensorDictModule, *,
                 gamma: float = 0.99, adversary_bound: float | None = None):
        super().__init__(gamma=gamma)
        self._add_network(user_actor, "user_actor")
        self._add_network(adversary_actor, "adversary_actor")
        self.adversary_bound = adversary_bound

    def critic_targets(self, batch: TensorDictBase, params: TensorDictBase | None,
                       *critics: tuple[str, str, str]):
        """TD targets of critics ``(name, out_key, stream)`` at s' with both target actors."""
        with torch.no_grad():
            nxt = self.target_actions(batch, params, "user_actor", "adversary_actor")
            return [self.td_target(batch, stream,
                                   self.network(name, params, nxt, target=True).get(key))
                    for name, key, stream in critics]

    def adversary_diagnostics(self, mu) -> dict:
        return adversary_diagnostics(mu, self.adversary_bound)


def adversary_diagnostics(mu: torch.Tensor, bound: float | None) -> dict:
    """Mean ‖μ(s)‖ and, with a bound, the fraction of components within 1 % of it."""
    out = {"adversary_norm": mu.norm(dim=-1).mean()}
    if bound is not None:
        out["adversary_saturation"] = saturation(mu, bound)
    return out


def half_mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return 0.5 * (pred - target).pow(2).mean()


def saturation(action: torch.Tensor, bound: float, tol: float = 0.01) -> torch.Tensor:
    """Fraction of action components within ``tol`` (relative) of a symmetric bound."""
    return (action.abs() >= (1 - tol) * bound).float().mean()
