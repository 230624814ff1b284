"""One Ornstein–Uhlenbeck process per player (SPEC §3).

TorchRL's ``OrnsteinUhlenbeckProcessModule`` keeps its state under fixed root keys, so two of
them in one policy would share (or crash on) one noise process. ``PlayerOUNoise`` gives each
player its own state keys; everything else is TorchRL's module.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.modules import OrnsteinUhlenbeckProcessModule


class PlayerOUNoise(OrnsteinUhlenbeckProcessModule):
    """OU exploration for the action at ``(player, "action")`` with per-player state keys.

    ``sigma`` is given in units of the player's bound (SPEC: "scaled to each player's
    bound"): the process runs with ``sigma * half_range`` of the action spec. ``eps`` stays
    at 1 (the paper uses constant noise); the result is clipped to the spec's bounds.
    """

    def __init__(
        self,
        player: str,
        spec: Bounded,
        *,
        sigma: float = 0.2,
        theta: float = 0.15,
        dt: float = 0.01,
        mu: float = 0.0,
    ):
        half_range = ((spec.space.high - spec.space.low) / 2).reshape(-1)[0].item()
        super().__init__(
            spec=spec,
            eps_init=1.0,
            eps_end=1.0,
            theta=theta,
            mu=mu,
            sigma=sigma * half_range,
            dt=dt,
            action_key=(player, "action"),
            # clipped in forward, by the clamp TorchRL's safety hook ends in: the hook's
            # generic walk over the Composite spec cost ~120 us of every collected step
            safe=False,
        )
        low, high = spec.space.low, spec.space.high
        self.register_buffer("_low", low.detach().clone(), persistent=False)
        self.register_buffer("_high", high.detach().clone(), persistent=False)
        old = [self.ou.noise_key, self.ou.steps_key]
        self.ou._noise_key = f"_ou_noise_{player}"
        self.ou._steps_key = f"_ou_steps_{player}"
        self.ou.out_keys = [self.ou.noise_key, self.ou.steps_key]
        self.out_keys = [self.ou.key] + self.ou.out_keys
        spec_td = Composite({k: v for k, v in self._spec.items(True, True) if k not in old})
        for key in self.ou.out_keys:
            spec_td[key] = None
        self._spec = spec_td
        self.player = player

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = super().forward(tensordict)
        # what ``safe=True`` does: Bounded.project clamps a value outside the box and
        # leaves one inside it as it is, which is what clamp does to it
        key = self.ou.key
        action = tensordict.get(key)
        low, high = self._low.expand_as(action), self._high.expand_as(action)
        tensordict.set(key, torch.clamp(action, low, high))
        return tensordict

    @property
    def state_keys(self) -> list[str]:
        return list(self.ou.out_keys)

