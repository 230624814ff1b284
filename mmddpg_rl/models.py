"""Actor and critic networks as TensorDict modules (SPEC §3: [256, 256], tanh in actors)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP
from tensordict.utils import NestedKey
from .errors import bad_value


class ScaledTanh(nn.Module):
    """Squashes to (-1, 1) and maps affinely onto [low, high] per dimension."""

    def __init__(self, low: torch.Tensor, high: torch.Tensor):
        super().__init__()
        low = torch.as_tensor(low, dtype=torch.float32)
        high = torch.as_tensor(high, dtype=torch.float32)
        self.register_buffer("loc", (high + low) / 2)
        self.register_buffer("scale", (high - low) / 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.loc + self.scale * torch.tanh(x)


class ConcatMLP(nn.Module):
    """MLP over the concatenation of its inputs (a critic of several keys)."""

    def __init__(self, in_features: int, hidden: Sequence[int], activation: type[nn.Module]):
        super().__init__()
        self.mlp = MLP(
            in_features=in_features,
            out_features=1,
            num_cells=list(hidden),
            activation_class=activation,
        )

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat(inputs, dim=-1))


ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


def activation(name: str) -> type[nn.Module]:
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise bad_value("activation", name, f"one of {sorted(ACTIVATIONS)}") from None


def make_actor(
    obs_dim: int,
    low: torch.Tensor,
    high: torch.Tensor,
    *,
    out_key: NestedKey,
    hidden: Sequence[int] = (256, 256),
    hidden_activation: str = "tanh",
) -> TensorDictModule:
    """Deterministic actor ``"observation" -> out_key``, output squashed into [low, high]."""
    low = torch.as_tensor(low, dtype=torch.float32)
    net = nn.Sequential(
        MLP(
            in_features=obs_dim,
            out_features=low.shape[-1],
            num_cells=list(hidden),
            activation_class=activation(hidden_activation),
        ),
        ScaledTanh(low, high),
    )
    return TensorDictModule(net, in_keys=["observation"], out_keys=[out_key])


def make_critic(
    in_keys: Sequence[NestedKey],
    in_features: int,
    *,
    out_key: NestedKey,
    hidden: Sequence[int] = (256, 256),
    hidden_activation: str = "relu",
) -> TensorDictModule:
    """Q-network ``in_keys -> out_key`` (shape [..., 1])."""
    net = ConcatMLP(in_features, hidden, activation(hidden_activation))
    return TensorDictModule(net, in_keys=list(in_keys), out_keys=[out_key])


Forward = Callable[..., torch.Tensor]


def functional_forward(module: nn.Module) -> Forward | None:
    """``f(params, *inputs)``: ``module(*inputs)`` computed with ``params`` in place of its own.

    For the networks built here (``nn.Sequential`` / TorchRL ``MLP`` of ``nn.Linear`` and
    activations, ``ScaledTanh``, ``ConcatMLP``) it runs the very operations of their own
    ``forward`` (``F.linear``, the activation modules, the affine tanh) on the tensors of
    ``params`` (a TensorDict laid out like ``TensorDict.from_module(module)``), so the result
    is bitwise that of ``params.to_module(module)`` + ``module(*inputs)``, without swapping
    parameters in and out (which costs most of a small network's forward). ``None`` for
    a module it does not know: callers then fall back to ``to_module``.
    """
    if isinstance(module, ConcatMLP):
        inner = functional_forward(module.mlp)
        if inner is None:
            return None
        return lambda p, *xs: inner(p.get("mlp"), torch.cat(xs, dim=-1))
    if isinstance(module, MLP) and not isinstance(module.out_features, int):
        return None  # MLP reshapes a tuple out_features; not built here
    if isinstance(module, nn.Sequential):
        steps = []
        for name, child in module.named_children():
            f = functional_forward(child)
            if f is None:
                return None
            stateful = any(True for _ in child.parameters()) or any(True for _ in child.buffers())
            steps.append((name, f, stateful))

        def sequential(p, x):
            for name, f, stateful in steps:
                x = f(p.get(name) if stateful else None, x)
            return x

        return sequential
    if isinstance(module, nn.Linear):
        if module.bias is None:
            return lambda p, x: F.linear(x, p.get("weight"))
        return lambda p, x: F.linear(x, p.get("weight"), p.get("bias"))
    if isinstance(module, ScaledTanh):
        return lambda p, x: p.get("loc") + p.get("scale") * torch.tanh(x)
    if isinstance(module, tuple(ACTIVATIONS.values())):
        return lambda p, x: module(x)
    return None


def linear_weight_keys(module: nn.Module) -> list[tuple[str, ...]]:
    """The keys, as in ``TensorDict.from_module(module)``, of every ``nn.Linear`` weight
    matrix of ``module``: the parameters seeds trained together store transposed
    (:mod:`mmddpg_rl.seed_batch`)."""
    return [(*name.split("."), "weight") if name else ("weight",)
            for name, m in module.named_modules() if isinstance(m, nn.Linear)]


def run_with(module: TensorDictModule, forward: Forward | None, params, td):
    """``module(td)`` with ``params``: through ``forward`` when there is one, else swapped in."""
    if forward is None:
        with params.to_module(module):
            return module(td)
    out = forward(params.get("module"), *(td.get(k) for k in module.in_keys))
    td.set(module.out_keys[0], out)
    return td


def fast_forward(module) -> Forward | None:
    """:func:`functional_forward` of a single-output ``TensorDictModule``'s network."""
    if type(module) is TensorDictModule and len(module.out_keys) == 1:
        return functional_forward(module.module)
    return None
