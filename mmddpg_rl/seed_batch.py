"""K seeds of one (env, algo) trained together in one process.

Each seed's networks are built exactly as a lone run builds them (``torch.manual_seed(seed)``
then the algorithm's ``build``), so every seed starts from the parameters it would have had
alone. Their parameters are then stacked along a leading seed dimension into one *template*
loss that keeps its attribute names, so the single-run machinery applies unchanged:
``params_of`` and the optimiser (Adam is elementwise, so one fused Adam over stacked leaves
is K independent Adams with the same hyperparameters), ``FusedSoftUpdate`` (one lerp per
leaf), ``state_dict``.

The loss phases run under ``torch.vmap`` over (seed parameters, seed minibatch): the very same
loss code computes seed k's losses from seed k's parameters and seed k's data only. The
per-seed losses are summed for one backward pass; no parameter is shared between seeds, so
the gradient reaching seed k's parameters is exactly the gradient of seed k's own loss, and
every reduction (batch means, MMDDPG's normalisers M1/M2, diagnostics) stays per seed.

Collection runs the same stacked parameters: each actor of the exploration policy is wrapped
in :class:`SeedStacked`, which vmaps it over the seed dimension of a ``[K]`` batch of envs;
the exploration noise modules act row-wise on that batch, one independent process per seed.
Replay is one TensorDict buffer whose items hold one transition per seed; its sampler
(:class:`PerSeedSampler`) draws each seed's minibatch from that seed's own column.

Layout: the batch stores every per-seed weight matrix *transposed* (a weight ``W`` of shape
``[out, in]`` as the contiguous ``[K, in, out]`` stack of ``W^T``), and the networks get
``W`` back as a view (:func:`network_view`). Under ``vmap`` a linear layer multiplies by
``W^T`` in one ``bmm``, so this layout feeds it contiguous memory, and ``bmm``'s backward
produces the weight gradient already in the stored layout (autograd keeps it rather than
copying it into a row-major tensor), while fused Adam, which copies any non-contiguous
tensor, still sees contiguous leaves. Which leaves are stored so is declared per parameter
(:func:`transposed_leaves`: the networks' ``nn.Linear`` weights); :class:`SeedLayout`
converts a batch's state to and from its seeds' lone-run, row-major states (checkpoints).
"""

from __future__ import annotations

from dataclasses import replace

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler

from .algorithms import Parts
from .models import fast_forward, linear_weight_keys, run_with
from .storage import RowStorage


def stack_parts(template: Parts, members: list[Parts]) -> Parts:
    """``template`` with every functional parameter set replaced by the members' stacked.

    The template's loss is modified in place (its own initial parameters are discarded);
    its learning-rate groups are remapped to the stacked leaves.
    """
    loss, k = template.loss, len(members)
    transposed = transposed_leaves(loss)
    replaced: dict[int, torch.Tensor] = {}
    for name, own in loss.parameter_sets().items():
        sets = [m.loss.parameter_sets()[name] for m in members]

        def stack(key, first, *rest):
            data = seed_stack([first.data, *(r.data for r in rest)],
                              transposed=(name, *key) in transposed)
            if isinstance(first, nn.Parameter):
                return nn.Parameter(data, requires_grad=first.requires_grad)
            return data

        stacked = sets[0].named_apply(stack, *sets[1:], nested_keys=True, batch_size=[k],
                                      filter_empty=False)
        for key, leaf in own.items(True, True):
            replaced[id(leaf)] = stacked.get(key)
        setattr(loss, name, TensorDictParams(stacked, no_convert=True))
    groups = {g: ([replaced[id(p)] for p in params], lr)
              for g, (params, lr) in template.groups.items()}
    return replace(template, groups=groups, policy=_stacked_policy(template))


def transposed_leaves(loss) -> frozenset[tuple[str, ...]]:
    """The leaves, ``(parameter set, *key)``, the batch stores transposed: each network's
    ``nn.Linear`` weights (:func:`mmddpg_rl.models.linear_weight_keys`), live and target."""
    return frozenset((prefix + name + "_params", *key) for name in loss.networks
                     for key in linear_weight_keys(getattr(loss, name))
                     for prefix in ("", "target_"))


def seed_stack(tensors: list[torch.Tensor], *, transposed: bool) -> torch.Tensor:
    """K seeds' row-major tensors in the batch layout: stacked, and each matrix transposed
    where the layout says so."""
    stacked = torch.stack(tensors)
    return (stacked.mT if transposed else stacked).contiguous()


def network_view(stacked: TensorDictBase, transposed) -> TensorDictBase:
    """The batch's stacked leaves as the networks take them: each stored ``W^T`` (keys in
    ``transposed``) as ``W``, a view."""
    return stacked.named_apply(lambda key, v: v.mT if key in transposed else v,
                               nested_keys=True)


class SeedLayout:
    """How a seed batch's state maps to its seeds' lone-run states, declared per parameter:
    the loss's stacked leaves in ``transposed`` (and their optimiser state) are stored
    transposed, everything else as stacked; 0-d tensors are shared. Checkpoints are always
    a lone run's row-major tensors."""

    def __init__(self, parts: Parts):
        loss = parts.loss
        transposed = transposed_leaves(loss)
        self.loss_keys = frozenset(".".join(key) for key in transposed)
        leaves = {id(loss.parameter_sets()[key[0]].get(key[1:])) for key in transposed}
        # the optimiser's state is indexed by its parameters in group order
        self.optimizer_params = [id(p) in leaves for params, _ in parts.groups.values()
                                 for p in params]

    def _map(self, states: list[dict], fn) -> dict:
        """The first state's layout, each tensor replaced by ``fn(that tensor in every
        state, stored transposed?)``; ``states``: dicts with ``loss`` / ``optimizer``."""
        first = states[0]
        out = dict(first)
        if "loss" in first:
            out["loss"] = {key: fn([s["loss"][key] for s in states], key in self.loss_keys)
                           for key in first["loss"]}
        if "optimizer" in first:
            opt = first["optimizer"]
            out["optimizer"] = {**opt, "state": {
                i: {name: fn([s["optimizer"]["state"][i][name] for s in states],
                             self.optimizer_params[int(i)]) for name in entry}
                for i, entry in opt["state"].items()}}
        return out

    def slice(self, state: dict, k: int) -> dict:
        """Seed k's part of the batch's ``loss`` / ``optimizer`` state, as its lone run
        holds it (row-major)."""
        def one(values, transposed):
            (value,) = values
            if not value.ndim:
                return value.clone()
            return (value.mT if transposed else value)[k].clone(
                memory_format=torch.contiguous_format)

        return self._map([state], one)

    def stack(self, states: list[dict]) -> dict:
        """The inverse of :meth:`slice`: K seeds' ``loss`` / ``optimizer`` states in the
        batch layout."""
        return self._map(states, lambda values, transposed: seed_stack(
            values, transposed=transposed) if values[0].ndim else values[0])


def num_seeds(loss) -> int:
    return next(iter(loss.parameter_sets().values())).batch_size[0]


class SeedBatchLoss(nn.Module):
    """The template loss's two phases, vmapped over the seed dimension.

    Every entry of the result has shape ``[K]``: entry k is exactly what the single-run loss
    returns for seed k's parameters and minibatch ``batch[k]``. Each seed's parameters are
    passed to the loss explicitly (its phases' ``params``). A loss may draw random numbers
    (``randomness="different"``): each seed gets its own draws.
    """

    def __init__(self, loss):
        super().__init__()
        self.loss = loss
        params = TensorDict(batch_size=[num_seeds(loss)])
        for name, stacked in loss.parameter_sets().items():
            for key, leaf in stacked.items(True, True):
                params.set((name, *(key if isinstance(key, tuple) else (key,))), leaf)
        self.__dict__["params"] = params  # the stacked leaves themselves (gradients flow)
        self._transposed = transposed_leaves(loss)
        self._phases = {which: torch.vmap(getattr(loss, which), in_dims=(0, 0),
                                          randomness="different")
                        for which in ("critic_losses", "actor_losses")}

    @property
    def out_keys(self) -> list[str]:
        return self.loss.out_keys

    def critic_losses(self, batch: TensorDictBase) -> dict:
        return self._phases["critic_losses"](batch, self._view())

    def actor_losses(self, batch: TensorDictBase) -> dict:
        return self._phases["actor_losses"](batch, self._view())

    def _view(self) -> TensorDictBase:
        return network_view(self.params, self._transposed)


class SeedStacked(TensorDictModuleBase):
    """One TensorDict module, run with seed k's parameters on row k of a ``[K]`` batch."""

    def __init__(self, module: TensorDictModuleBase, params: TensorDictParams):
        super().__init__()
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)
        self.__dict__["module"] = module  # not a submodule: its own parameters are unused
        # views of the stored leaves, made once: they follow every optimiser step and load
        self.__dict__["params"] = network_view(params.data, set(linear_weight_keys(module)))

        forward = fast_forward(module)

        def one_seed(p, td):
            return run_with(module, forward, p, td)

        self._vmapped = torch.vmap(one_seed, in_dims=(0, 0))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self._vmapped(self.params, tensordict.select(*self.in_keys))
        return tensordict.update(out.select(*self.out_keys))


def _stacked_policy(template: Parts) -> TensorDictSequential:
    """The exploration policy with each of the loss's networks run per seed."""
    loss = template.loss
    networks = {id(getattr(loss, name)): name for name in loss.networks}
    modules = []
    for module in template.policy.module:
        name = networks.get(id(module))
        modules.append(module if name is None
                       else SeedStacked(module, getattr(loss, f"{name}_params")))
    return TensorDictSequential(*modules)


class PerSeedSampler(RandomSampler):
    """Uniform minibatch indices drawn independently for each seed, within its own column.

    The storage holds items of batch ``[K]`` (one transition per seed); the sample is seed
    major, ``[K * batch_size]``, and reshaped to ``[K, batch_size]`` by :func:`sample`.
    """

    def __init__(self, num_seeds: int):
        super().__init__()
        self.num_seeds = num_seeds

    def sample(self, storage, batch_size: int):
        if len(storage) == 0:
            raise RuntimeError("Cannot sample from an empty storage.")
        k = self.num_seeds
        rows = torch.randint(len(storage), (k, batch_size))
        cols = torch.arange(k).unsqueeze(-1).expand(k, batch_size)
        return (rows.reshape(-1), cols.reshape(-1)), {}


def make_buffer(capacity: int, batch_size: int, seeds: int, device="cpu"
                ) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(storage=RowStorage(capacity, device=device),
                                  sampler=PerSeedSampler(seeds), batch_size=batch_size)


def sample(buffer: TensorDictReplayBuffer, seeds: int) -> TensorDictBase:
    return buffer.sample().exclude("index").reshape(seeds, -1)
