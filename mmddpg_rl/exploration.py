"""One Ornstein–Uhlenbeck process per player (SPEC §3).

TorchRL's ``OrnsteinUhlenbeckProcessModule`` keeps its state under fixed root keys, so two of
them in one policy would share (or crash on) one noise process. ``PlayerOUNoise`` gives each
player its own state keys; the process, its parameters and its state are TorchRL's module.

Its step runs on a short path (issue 36: TorchRL's generic one cost ~230 µs of every
collected step per player, the OU arithmetic ~40 µs of it): the same tensor operations in
the same order on the same values, so the same noise to the bit
(``tests/test_exploration.py`` checks it against TorchRL's own step), with the key
lookups, shape handling and annealed sigma of the generic path read once.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import expand_right
from torchrl.data import Bounded, Composite
from torchrl.envs.utils import ExplorationType, exploration_type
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
        is_init = tensordict.get(self.is_init_key, None)
        if self.ou.m != 0 or is_init is None:
            return self._clamped(super().forward(tensordict))  # annealing, or no is_init
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict  # deterministic: no noise, as TorchRL's module does
        return self._step(tensordict, is_init)

    def _clamped(self, tensordict: TensorDictBase) -> TensorDictBase:
        # what ``safe=True`` does: Bounded.project clamps a value outside the box and
        # leaves one inside it as it is, which is what clamp does to it
        key = self.ou.key
        action = tensordict.get(key)
        low, high = self._low.expand_as(action), self._high.expand_as(action)
        tensordict.set(key, torch.clamp(action, low, high))
        return tensordict

    def _step(self, tensordict: TensorDictBase, is_init: torch.Tensor) -> TensorDictBase:
        """TorchRL's ``_OrnsteinUhlenbeckProcess.add_sample`` followed by the clamp, op for
        op, for a constant sigma (``ou.m == 0``, as this module builds it)."""
        ou = self.ou
        action = tensordict.get(ou.key)
        is_init = self._init_mask(is_init, tensordict.get(ou.key[:-1]).batch_size)
        if ou.steps_key in tensordict.keys():
            noise, steps = tensordict.get(ou.noise_key), tensordict.get(ou.steps_key)
        else:  # a first step: the process starts at rest
            device = tensordict.device or ou._empty_tensor_device.device
            noise = torch.zeros(action.shape, device=device)
            steps = torch.zeros(is_init.shape, dtype=torch.long, device=device)
        if bool(is_init.any()):  # an episode starts: its process restarts at rest
            noise = torch.masked_fill(noise, expand_right(is_init, noise.shape), 0)
            steps = torch.masked_fill(steps, expand_right(is_init, steps.shape), 0)
        prev = noise + ou.x0
        noise = (prev + ou.theta * (ou.mu - prev) * ou.dt
                 + self._sigma_step(prev) * torch.randn_like(prev))
        tensordict.set(ou.noise_key, noise - ou.x0)
        low, high = self._low.expand_as(action), self._high.expand_as(action)
        tensordict.set(ou.key, torch.clamp(action + self.eps * noise, low, high))
        tensordict.set(ou.steps_key, steps + 1)
        return tensordict

    def _sigma_step(self, prev: torch.Tensor) -> torch.Tensor:
        """``current_sigma(n) * sqrt(dt)`` as TorchRL computes it (a float32 tensor of
        prev's shape); with a constant sigma the same tensor every step, made once."""
        cached = self.__dict__.get("_sigma_cache")
        if cached is None or cached.shape != prev.shape or cached.device != prev.device:
            steps = torch.zeros(prev.shape, dtype=torch.long, device=prev.device)
            cached = self.ou.current_sigma(steps) * np.sqrt(self.ou.dt)
            self.__dict__["_sigma_cache"] = cached  # not a buffer: never saved
        return cached

    @staticmethod
    def _init_mask(is_init: torch.Tensor, batch: torch.Size) -> torch.Tensor:
        """``is_init`` (the done spec's shape) brought to the action group's batch shape, as
        ``add_sample`` brings it."""
        if is_init.ndim > 1 and is_init.shape[-1] == 1:
            is_init = is_init.squeeze(-1)
        if len(batch) >= is_init.ndim:
            is_init = expand_right(is_init, batch)
        else:
            is_init = is_init.sum(tuple(range(len(batch), is_init.ndim)), dtype=torch.bool)
        if is_init.shape != batch:
            raise ValueError(f"is_init of shape {tuple(is_init.shape)} does not fit the "
                             f"action group's batch {tuple(batch)}")
        return is_init

    @property
    def state_keys(self) -> list[str]:
        return list(self.ou.out_keys)

