"""The replay buffer's storage: TorchRL's ``LazyTensorStorage`` with the training loop's two
hot calls on a short path.

The trainer writes one row per env step and reads one minibatch per update. On a lone CPU
run at batch 128 the stock storage spent ~160 µs on the write and ~260 µs on the read
(issue 36: ~10 % of a DDPG step), most of it generic work: the read first slices the filled
part of the storage (``storage[:len]``, a new TensorDict) and then indexes that, and the
write walks the nested TensorDict key by key through ``__setitem__``'s checks. Here the
read indexes the storage directly (the sampler's indices are within the filled part by
construction) and the write copies the row's leaves into the storage's own tensors.

Both give exactly the rows and minibatches the stock storage gives (same indices, same
values, same state dict; ``tests/test_storage.py``), and anything off the short path (a
first write, a slice, keys that differ from the storage's) goes to TorchRL's own code.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage


class RowStorage(LazyTensorStorage):
    """``LazyTensorStorage`` whose row writes and minibatch reads skip the generic path."""

    _leaves: list | None = None  # [(key, storage tensor)], once initialised

    def _storage_leaves(self) -> list:
        if self._leaves is None:
            self._leaves = [(k, self._storage.get(k)) for k in self._storage.keys(True, True)]
        return self._leaves

    def set(self, cursor, data, *, set_cursor: bool = True):
        leaves = self._fast_leaves(cursor, data)
        if leaves is None:
            self._leaves = None  # the generic path may (re)build the storage
            return super().set(cursor, data, set_cursor=set_cursor)
        if set_cursor:
            self._set_last_cursor(cursor)
            self._get_new_len(data, cursor)
        for store, value in leaves:
            store[cursor] = value  # what TensorDict's indexed write does per leaf
        self._bump_mutation_revision()

    def _fast_leaves(self, cursor, data) -> list | None:
        """``[(storage tensor, row tensor)]`` when the write can go leaf by leaf: an
        initialised storage, a plain TensorDict holding exactly the storage's keys, a 1-D
        index along the first dim; else None."""
        if not (self.initialized and type(data) is TensorDict and self._storage_keys is None
                and isinstance(cursor, torch.Tensor) and cursor.dim() == 1
                and cursor.dtype == torch.long and data.batch_dims >= 1
                and data.shape[0] == cursor.shape[0]):
            return None
        leaves = self._storage_leaves()
        out = []
        try:
            for key, store in leaves:
                value = data.get(key)
                if value.shape[1:] != store.shape[1:] or value.dtype != store.dtype:
                    return None
                out.append((store, value))
        except KeyError:
            return None
        if len(out) != sum(1 for _ in data.keys(True, True)):
            return None  # keys the storage lacks: TorchRL's path says so
        return out

    def get(self, index):
        # the sampler's indices lie within the filled rows, so indexing the whole storage
        # gives what indexing its filled slice gives, without building that slice first
        rows = index[0] if isinstance(index, tuple) and index else index
        if (self.initialized and isinstance(rows, torch.Tensor) and rows.dtype == torch.long
                and rows.numel() and (not isinstance(index, tuple) or all(
                    isinstance(i, torch.Tensor) and i.dtype == torch.long for i in index))):
            low, high = torch.aminmax(rows)
            if int(low) >= 0 and int(high) < self._len_along_dim0:
                return self._storage[index]
        return super().get(index)  # anything else, out-of-range errors included

    def load_state_dict(self, state_dict):
        self._leaves = None
        return super().load_state_dict(state_dict)

    def _empty(self):
        self._leaves = None
        return super()._empty()
