"""The replay storage's short path (``mmddpg_rl.storage.RowStorage``) holds and returns
exactly what TorchRL's ``LazyTensorStorage`` holds and returns: same rows, same minibatches
for the same RNG, same state dict, same errors, alone and in a seed batch's layout."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from mmddpg_rl.seed_batch import PerSeedSampler, make_buffer, sample
from mmddpg_rl.storage import RowStorage


def _row(i: int, shape=(1,)) -> TensorDict:
    g = torch.Generator().manual_seed(i)
    return TensorDict({
        "observation": torch.randn(*shape, 5, generator=g),
        ("user", "action"): torch.rand(*shape, 2, generator=g),
        "next": TensorDict({"observation": torch.randn(*shape, 5, generator=g),
                            "cost": torch.rand(*shape, 1, generator=g),
                            "done": torch.rand(*shape, 1, generator=g) > 0.9},
                           batch_size=shape),
    }, batch_size=shape)


def _pair(capacity: int, **kw):
    return [TensorDictReplayBuffer(storage=cls(capacity), batch_size=16, **kw)
            for cls in (LazyTensorStorage, RowStorage)]


def _equal(a: TensorDict, b: TensorDict) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for k in a.keys(True, True):
        assert torch.equal(a.get(k), b.get(k)), k


@pytest.mark.parametrize("capacity", [7, 50])
def test_rows_samples_and_state_match_torchrl(capacity):
    stock, fast = _pair(capacity)
    for i in range(23):  # wraps round the capacity-7 storage three times
        for b in (stock, fast):
            b.extend(_row(i))
        if i in (0, 3, 22):
            torch.manual_seed(i)
            want = stock.sample()
            torch.manual_seed(i)
            _equal(want, fast.sample())
    assert len(stock) == len(fast)
    assert fast.storage._leaves is not None, "the rows never took the short path"
    _equal(stock.storage[:len(stock)], fast.storage[:len(fast)])
    n = len(stock)  # rows past the filled ones are uninitialised memory in both
    states = [b.state_dict()["_storage"] for b in (stock, fast)]
    assert {k: v for k, v in states[0].items() if k != "_storage"} == \
        {k: v for k, v in states[1].items() if k != "_storage"}
    _equal(*(TensorDict(s["_storage"], batch_size=[len(stock.storage._storage)])[:n]
             for s in states))
    assert stock._writer.state_dict() == fast._writer.state_dict()
    # several rows at once (a restored checkpoint's), through the same path
    many = torch.cat([_row(100 + i) for i in range(5)])
    for b in (stock, fast):
        b.extend(many)
    _equal(stock.storage[:len(stock)], fast.storage[:len(fast)])


def test_reads_outside_the_filled_rows_fail_as_torchrl_does():
    stock, fast = _pair(20)
    for b in (stock, fast):
        for i in range(3):
            b.extend(_row(i))
    for bad in (torch.tensor([5]), torch.tensor([-30])):
        with pytest.raises(IndexError):
            stock.storage.get(bad)
        with pytest.raises(IndexError):
            fast.storage.get(bad)
    _equal(stock.storage.get(torch.tensor([-1, 0])), fast.storage.get(torch.tensor([-1, 0])))


def test_rows_with_other_keys_take_torchrl_path():
    stock, fast = _pair(10)
    for b in (stock, fast):
        b.extend(_row(0))
    odd = _row(1)
    odd.set("extra", torch.zeros(1, 3))
    errors = []
    for b in (stock, fast):
        try:
            b.extend(odd.clone())
            errors.append(None)
        except Exception as exc:  # noqa: BLE001 - whatever TorchRL says, both say it
            errors.append(type(exc))
    assert errors[0] == errors[1]
    _equal(stock.storage[:len(stock)], fast.storage[:len(fast)])


def test_seed_batch_layout_matches_torchrl():
    k = 3
    stock = TensorDictReplayBuffer(storage=LazyTensorStorage(9), sampler=PerSeedSampler(k),
                                   batch_size=4)
    fast = make_buffer(9, 4, k)
    assert isinstance(fast.storage, RowStorage)
    for i in range(14):
        rows = _row(i, (k,)).unsqueeze(0)  # one buffer row, a column per seed
        for b in (stock, fast):
            b.extend(rows.clone())
    torch.manual_seed(0)
    want = sample(stock, k)
    torch.manual_seed(0)
    _equal(want, sample(fast, k))
