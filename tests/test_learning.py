"""Short learning runs on Reacher: every algorithm must clearly beat a random policy.

Reference numbers (SPEC §6, discounted cost, γ = 0.99, nominal Reacher-v5): random policy
34.4, zero action 9.8, SB3 DDPG after 10k steps 6.3. The budgets here are far smaller than the
paper's 100k steps, so the bar is "clearly below random" (half its cost) for every algorithm,
and "below the zero-action policy" for DDPG with a slightly larger budget.
"""

from __future__ import annotations

import pytest

from conftest import compose, tiny_overrides
from mmddpg_rl.algorithms import REGISTRY
from mmddpg_rl.checkpoint import load_user_policy
from mmddpg_rl.run_evaluation import nominal_cost
from mmddpg_rl.trainer import train

RANDOM_POLICY_COST = 34.4
ZERO_ACTION_COST = 9.8


def learn(tmp_path, store, algo, steps):
    run_id = train(compose([f"algo={algo}", "env=reacher", *tiny_overrides(
        tmp_path, store, total_steps=steps, learning_starts=1000, batch_size=128,
        buffer_size=100_000, checkpoint_every=100_000, log_every=1000)]))
    actor, _ = load_user_policy(tmp_path / "ck" / run_id)
    return float(nominal_cost(actor, "reacher", episodes=50, seed=123).mean())


@pytest.mark.parametrize("algo", sorted(REGISTRY))
def test_every_algorithm_learns_reacher(tmp_path, store, algo):
    cost = learn(tmp_path, store, algo, steps=3000)
    print(f"{algo}: nominal discounted cost after 3000 steps = {cost:.2f}")
    assert cost < 0.5 * RANDOM_POLICY_COST, cost


def test_ddpg_beats_zero_action(tmp_path, store):
    cost = learn(tmp_path, store, "ddpg", steps=5000)
    print(f"ddpg: nominal discounted cost after 5000 steps = {cost:.2f}")
    assert cost < ZERO_ACTION_COST, cost
