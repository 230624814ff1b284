"""Actor and critic networks as TensorDict modules (SPEC §3: [256, 256], tanh in actors)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP
from tensordict.utils import NestedKey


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


_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


def activation(name: str) -> type[nn.Module]:
    from .errors import bad_value

    try:
        return _ACTIVATIONS[name]
    except KeyError:
        raise bad_value("activation", name, f"one of {sorted(_ACTIVATIONS)}") from None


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
