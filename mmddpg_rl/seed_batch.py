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

Layout: the batch stores every per-seed matrix *transposed* (a weight ``W`` of shape
``[out, in]`` as the contiguous ``[K, in, out]`` stack of ``W^T``), and the networks get
``W`` back as a view (:func:`network_view`). Under ``vmap`` a linear layer multiplies by
``W^T`` in one ``bmm``, so this layout feeds it contiguous memory, and ``bmm``'s backward
produces the weight gradient already in the stored layout (autograd keeps it rather than
copying it into a row-major tensor), while fused Adam, which copies any non-contiguous
tensor, still sees contiguous leaves. :func:`seed_stack` and :func:`seed_slice` convert
between this layout and a lone run's row-major tensors (checkpoints are always row-major).
"""

from __future__ import annotations

import copy
from dataclasses import replace

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler

from .algorithms import Parts
from .models import fast_forward, run_with


def stack_parts(template: Parts, members: list[Parts]) -> Parts:
    """``template`` with every functional parameter set replaced by the members' stacked.

    The template's loss is modified in place (its own initial parameters are discarded);
    its learning-rate groups are remapped to the stacked leaves.
    """
    loss, k = template.loss, len(members)
    replaced: dict[int, torch.Tensor] = {}
    for name, own in loss.parameter_sets().items():
        sets = [m.loss.parameter_sets()[name] for m in members]

        def stack(first, *rest):
            data = seed_stack([first.data, *(r.data for r in rest)])
            if isinstance(first, nn.Parameter):
                return nn.Parameter(data, requires_grad=first.requires_grad)
            return data

        stacked = sets[0].apply(stack, *sets[1:], batch_size=[k], filter_empty=False)
        for key, leaf in own.items(True, True):
            replaced[id(leaf)] = stacked.get(key)
        setattr(loss, name, TensorDictParams(stacked, no_convert=True))
    groups = {g: ([replaced[id(p)] for p in params], lr)
              for g, (params, lr) in template.groups.items()}
    return replace(template, groups=groups, policy=_stacked_policy(template))


def _swap_matrices(stacked: torch.Tensor) -> torch.Tensor:
    """A stack of K matrices with each one transposed (a view); any other stack as it is.

    The one place that says which stacked tensors the batch layout transposes: both ways
    between the stored ``W^T`` and the networks' (and a lone run's) ``W``.
    """
    return stacked.mT if stacked.ndim == 3 else stacked


def seed_stack(tensors: list[torch.Tensor]) -> torch.Tensor:
    """K seeds' row-major tensors in the batch layout: stacked, matrices transposed."""
    return _swap_matrices(torch.stack(tensors)).contiguous()


def network_view(stacked: TensorDictBase) -> TensorDictBase:
    """The batch's stacked leaves as the networks take them: each matrix as ``W`` (a view)."""
    return stacked.apply(_swap_matrices)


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
        self._phases = {which: torch.vmap(getattr(loss, which), in_dims=(0, 0),
                                          randomness="different")
                        for which in ("critic_losses", "actor_losses")}

    @property
    def out_keys(self) -> list[str]:
        return self.loss.out_keys

    def critic_losses(self, batch: TensorDictBase) -> dict:
        return self._phases["critic_losses"](batch, network_view(self.params))

    def actor_losses(self, batch: TensorDictBase) -> dict:
        return self._phases["actor_losses"](batch, network_view(self.params))


class SeedStacked(TensorDictModuleBase):
    """One TensorDict module, run with seed k's parameters on row k of a ``[K]`` batch."""

    def __init__(self, module: TensorDictModuleBase, params: TensorDictParams):
        super().__init__()
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)
        self.__dict__["module"] = module  # not a submodule: its own parameters are unused
        # views of the stored leaves, made once: they follow every optimiser step and load
        self.__dict__["params"] = network_view(params.data)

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
    return TensorDictReplayBuffer(storage=LazyTensorStorage(capacity, device=device),
                                  sampler=PerSeedSampler(seeds), batch_size=batch_size)


def sample(buffer: TensorDictReplayBuffer, seeds: int) -> TensorDictBase:
    return buffer.sample().exclude("index").reshape(seeds, -1)


# --------------------------------------------------------------------------- one seed's state
def stack_seed_states(states: list):
    """The inverse of :func:`seed_slice`: K seeds' states stacked in the batch layout (0-d
    tensors shared)."""
    first = states[0]
    if isinstance(first, torch.Tensor):
        return seed_stack(states) if first.ndim else first
    if isinstance(first, dict):
        return {key: stack_seed_states([s[key] for s in states]) for key in first}
    if isinstance(first, list):
        return [stack_seed_states([s[i] for s in states]) for i in range(len(first))]
    return first


def seed_slice(value, k: int):
    """Seed k's part of a stacked state (nested dicts/lists of tensors; 0-d tensors shared),
    row-major, as the seed's lone run holds it."""
    if isinstance(value, torch.Tensor):
        if not value.ndim:
            return value.clone()
        return _swap_matrices(value)[k].clone(memory_format=torch.contiguous_format)
    if isinstance(value, dict):
        return {key: seed_slice(v, k) for key, v in value.items()}
    if isinstance(value, list):
        return [seed_slice(v, k) for v in value]
    return copy.deepcopy(value)
