"""The fused soft update is TorchRL's SoftUpdate, bit for bit."""

from __future__ import annotations

import copy

import pytest
import torch
from torchrl.objectives import SoftUpdate

from conftest import compose
from mmddpg_rl.algorithms import get_algorithm
from mmddpg_rl.envs import make_env
from mmddpg_rl.objectives import FusedSoftUpdate


@pytest.mark.parametrize("algo", ["ddpg", "mmddpg", "nr_ddpg"])
def test_fused_soft_update_matches_softupdate(algo):
    spec = get_algorithm(algo)
    env = make_env("reacher", adversary_force=spec.uses_force)
    torch.manual_seed(0)
    loss = spec.build(compose([f"algo={algo}"]), env).loss
    other = copy.deepcopy(loss)
    fused, plain = FusedSoftUpdate(loss, tau=0.05), SoftUpdate(other, tau=0.05)
    for step in range(3):
        with torch.no_grad():  # move the online parameters, as an optimiser would
            for a, b in zip(loss.parameters(), other.parameters()):
                noise = torch.randn_like(a)
                a.add_(noise)
                b.add_(noise)
        fused.step()
        plain.step()
        sa, sb = loss.state_dict(), other.state_dict()
        for key in sa:
            assert torch.equal(sa[key], sb[key]), (step, key)
    targets = [k for k in sa if k.startswith("target_")]
    assert targets and any(not torch.equal(sa[k], sa[k.replace("target_", "", 1)])
                           for k in targets)
