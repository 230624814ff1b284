"""MMDDPG's actor phase in one pass of Q1 gives the two-pass gradients (issue 36 item 3).

The one-pass phase (``FractionalMinimaxLoss.one_pass``, the default) evaluates Q1 once at
``(s, π(s), μ(s))`` with μ through a gradient reversal; the two-pass reference evaluates it
once per player with the other's action detached. On the same weights and minibatch both
must give each player the same gradient (to float32 tolerance; on the CPU they are in fact
bitwise equal, checked too) and the same logged values, bitwise: for a lone run at the
Table II sizes on each normaliser (clamp, abs, the floor), and for seeds trained together
(the vmapped phase).
"""

from __future__ import annotations

import pytest
import torch

from conftest import compose


def _learner(overrides, seeds=1):
    from mmddpg_rl.algorithms import get_algorithm
    from mmddpg_rl.run_set import buffer_keys, run_set
    from mmddpg_rl.update import learning

    cfg = compose(["algo=mmddpg", "buffer_size=1000", "batch_size=128", *overrides,
                   *([f"seeds={list(range(seeds))}"] if seeds > 1 else [])])
    torch.manual_seed(0)
    runs = run_set(cfg)
    env, parts = runs.build(get_algorithm("mmddpg"), torch.device("cpu"))
    loss, optimizer, _ = learning(parts, cfg.algo)
    parts = runs.learning_parts(parts)
    buffer = runs.make_buffer(torch.device("cpu"))
    keys = buffer_keys(env)
    rows = 200
    data = env.rollout(rows, break_when_any_done=False).select(*keys).reshape(seeds, rows)
    env.close()
    for t in range(rows):
        runs.store(buffer, data[:, t])
    torch.manual_seed(1)
    batch = runs.sample(buffer)
    return loss, parts, optimizer, batch


def _phase(loss, parts, optimizer, batch, one_pass):
    loss.one_pass = one_pass
    try:
        optimizer.zero_grad(set_to_none=True)
        out = parts.loss.actor_losses(batch)
        (out["loss_user"] + out["loss_adversary"]).sum().backward()
    finally:
        loss.one_pass = True
    grads = {g["name"]: [None if p.grad is None else p.grad.clone() for p in g["params"]]
             for g in optimizer.param_groups}
    return grads, {k: v.detach().clone() for k, v in out.items()}


@pytest.mark.parametrize("overrides,seeds", [
    (["env=reacher"], 1),
    (["env=reacher", "algo.eps=1e-6", "algo.floor=0.1"], 1),
    (["env=reacher", "algo.denominator=abs"], 1),
    (["env=pusher"], 2),
])
def test_one_pass_gradients_equal_the_two_pass_ones(overrides, seeds):
    loss, parts, optimizer, batch = _learner(overrides, seeds)
    assert loss.one_pass  # the default
    one, one_out = _phase(loss, parts, optimizer, batch, True)
    two, two_out = _phase(loss, parts, optimizer, batch, False)
    for group in ("user", "adversary"):
        assert all(g is not None and torch.count_nonzero(g) for g in one[group]), group
        for a, b in zip(one[group], two[group]):
            torch.testing.assert_close(a, b, rtol=1.3e-6, atol=1e-5, msg=group)
        # the reversal is exact and the backward the same ops: equal to the bit on the CPU
        assert all(torch.equal(a, b) for a, b in zip(one[group], two[group])), group
    # no actor loss reaches a critic, in either form
    assert all(g is None for g in one["critic"]) and all(g is None for g in two["critic"])
    # every logged value (losses, normalisers, objective, diagnostics) is the same number
    assert one_out.keys() == two_out.keys()
    for key in one_out:
        assert torch.equal(one_out[key], two_out[key]), key


def test_a_schedule_may_not_step_one_of_the_coupled_entries_alone():
    """One pass couples loss_user and loss_adversary: a schedule stepping one of them alone
    would hand the other player a partial gradient, so it is refused."""
    from dataclasses import replace

    loss, parts, _, _ = _learner(["env=reacher"])
    keys = tuple(parts.loss_groups)
    split = replace(parts, schedule=lambda k: tuple(x for x in keys if x != "loss_adversary"))
    with pytest.raises(RuntimeError, match="stepped together"):
        split.active_losses(0)
    both = replace(parts, schedule=lambda k: keys)
    assert both.active_losses(0) == keys
    loss.one_pass = False  # two passes: each entry its own player's, any schedule goes
    try:
        assert split.active_losses(0) == tuple(x for x in keys if x != "loss_adversary")
    finally:
        loss.one_pass = True
