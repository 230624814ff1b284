"""TorchRL's ``SoftUpdate`` in one fused kernel call.

``SoftUpdate`` lerps target towards online parameters one network (tensordict) at a time,
a Python loop per gradient step (its cost: docs/speed.md). This subclass keeps its discovery and checks and replaces only the update by one
``torch._foreach_lerp_`` over every trainable leaf. Same arithmetic, same result.
"""

from __future__ import annotations

import torch
from torchrl.objectives import SoftUpdate


class FusedSoftUpdate(SoftUpdate):
    _pairs: tuple[list[torch.Tensor], list[torch.Tensor]] | None = None

    def _flat_pairs(self):
        sources, targets = [], []
        for key, source in self._sources.items(True, True):
            key = key if isinstance(key, tuple) else (key,)
            target = self._targets.get(("target_" + key[0], *key[1:]))
            sources.append(source.data)
            targets.append(target.data)
        return targets, sources

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized before step()")
        if self._pairs is None:
            self._pairs = self._flat_pairs()
        targets, sources = self._pairs
        torch._foreach_lerp_(targets, sources, 1 - self.eps)
