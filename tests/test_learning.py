"""Short learning runs on Reacher, judged against doing nothing.

SPEC §6: a random policy costs 34.4 and the zero action 9.8 (discounted, nominal Reacher-v5);
"below random" is a weak bar because an untrained actor (tanh of small outputs) already
acts almost like the zero action. So these tests compare each trained policy with the zero
action on the very same 50 evaluation episodes.

Budgets are far below the paper's 100k steps (seed 0, 1k random steps then learning), so the
bars differ per algorithm; the measured costs at 5k steps on the 2-core machine were
DDPG 6.5, PR-DDPG 7.7, NR-DDPG 8.4, MMDDPG (eps = 1) 7.5, TD3 6.8 (its defaults: delay 2,
smoothing 0.2 clipped at 0.5), against 9.1 for the zero action.
MMDDPG with the literal eps = 1e-6 and no floor is slower at such budgets (9.6 at 5k): while
the cost critic is untrained its batch mean M1 can be <= 0, D1 is then eps and the user's
first gradients are ~1e5 times too large, which holds Adam's step size down for thousands of
updates. The default normaliser (chosen by the ablation in results/ablations/mmddpg_eps/,
docs/design.md) does not, and default MMDDPG is held to the zero-action bar again. RARL (9.0
at 5k) is only required to be clearly below random here.
"""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from conftest import compose, tiny_overrides
from mmddpg_rl.checkpoint import load_user_policy
from mmddpg_rl.envs import USER_ACTION
from mmddpg_rl.run_evaluation import nominal_cost
from mmddpg_rl.trainer import train

#: every test here trains for thousands of steps: `make test` runs them, `make test-fast` not
pytestmark = pytest.mark.slow

RANDOM_POLICY_COST = 34.4
EPISODES, EVAL_SEED = 50, 123


class Zero(nn.Module):
    def forward(self, obs):
        return torch.zeros(*obs.shape[:-1], 2)


@pytest.fixture(scope="module")
def zero_action_cost() -> float:
    zero = TensorDictModule(Zero(), in_keys=["observation"], out_keys=[USER_ACTION])
    return float(nominal_cost(zero, "reacher", episodes=EPISODES, seed=EVAL_SEED).mean())


def learn(tmp_path, store, algo, steps, *extra):
    run_id = train(compose([f"algo={algo}", "env=reacher", *extra, *tiny_overrides(
        tmp_path, store, total_steps=steps, learning_starts=1000, batch_size=128,
        buffer_size=100_000, checkpoint_every=100_000, log_every=1000)]))
    actor, _ = load_user_policy(tmp_path / "ck" / run_id)
    return float(nominal_cost(actor, "reacher", episodes=EPISODES, seed=EVAL_SEED).mean())


# NR-DDPG gets 8k steps: at 5k its seed-0 policy sits on the edge, and which side depends on
# the CPU's float rounding (8.4 on the Xeon host, 9.38 on a 2-core AMD EPYC, worse than the
# zero action's 9.13 there; at 8k steps 5.99 on the EPYC, measured 2026-12-18)
# DDPG learns in test_seeds_trained_together_learn_like_lone_runs: a batch member's update
# is its lone run's (test_seed_batch), and the lone loop is held to its bar by the other
# algorithms here, so a lone DDPG run (51 s of the suite) would test nothing new
@pytest.mark.parametrize("algo,extra,ratio,steps", [
    ("pr_ddpg", [], 0.9, 5000),
    ("nr_ddpg", [], 0.97, 8000),
    ("td3", [], 0.9, 5000),
])
def test_learns_to_beat_the_zero_action(tmp_path, store, zero_action_cost, algo, extra, ratio,
                                        steps):
    assert 8.5 < zero_action_cost < 10.5  # SPEC §6: 9.8 over its own episodes
    cost = learn(tmp_path, store, algo, steps, *extra)
    print(f"{algo} {extra}: {cost:.2f} after {steps} steps; zero action {zero_action_cost:.2f}")
    assert cost < ratio * zero_action_cost, (cost, zero_action_cost)


# MMDDPG is held to a stronger bar, the zero action's, by
# test_default_mmddpg_learns_to_beat_the_zero_action (5k steps, two seeds), which also
# checks this one
@pytest.mark.parametrize("algo", ["rarl"])
def test_adversarial_training_stays_far_below_random(tmp_path, store, algo):
    cost = learn(tmp_path, store, algo, 3000)
    print(f"{algo}: {cost:.2f} after 3000 steps")
    assert cost < 0.5 * RANDOM_POLICY_COST, cost


def _batch_costs(tmp_path, store, algo, seeds="[0,1]"):
    from mmddpg_rl.trainer import train_seeds

    run_ids = train_seeds(compose([f"algo={algo}", "env=reacher", f"seeds={seeds}", *tiny_overrides(
        tmp_path, store, total_steps=5000, learning_starts=1000, batch_size=128,
        buffer_size=100_000, checkpoint_every=100_000, log_every=1000)]))
    costs = []
    for run_id in run_ids:
        actor, _ = load_user_policy(tmp_path / "ck" / run_id)
        costs.append(float(nominal_cost(actor, "reacher", episodes=EPISODES, seed=EVAL_SEED).mean()))
    return costs


def test_default_mmddpg_learns_to_beat_the_zero_action(tmp_path, store, zero_action_cost):
    """Two seeds of default MMDDPG trained together, 5k steps: each beats the zero action."""
    costs = _batch_costs(tmp_path, store, "mmddpg")
    print(f"default mmddpg seeds 0, 1 of a batch: {costs}; zero {zero_action_cost:.2f}")
    assert max(costs) < zero_action_cost, (costs, zero_action_cost)
    assert sum(costs) / len(costs) < 0.92 * zero_action_cost, (costs, zero_action_cost)
    assert max(costs) < 0.5 * RANDOM_POLICY_COST, costs  # adversarial training, far below random


def test_seeds_trained_together_learn_like_lone_runs(tmp_path, store, zero_action_cost):
    """A batch of two DDPG seeds learns as lone runs do at the same budget.

    Seeds differ a lot at 5k steps: lone DDPG runs measured 6.5 / 9.5 / 7.5 (seeds 0 / 1 / 2)
    and the two seeds of this batch 7.85 / 6.87, against 9.1 for the zero action. So the bar is
    on the batch's mean (lone seeds 0-2: 7.85), with each seed far below random.
    """
    costs = _batch_costs(tmp_path, store, "ddpg")
    print(f"ddpg seeds 0, 1 of a batch: {costs} after 5000 steps; zero {zero_action_cost:.2f}")
    assert sum(costs) / len(costs) < 0.9 * zero_action_cost, (costs, zero_action_cost)
    assert max(costs) < 0.5 * RANDOM_POLICY_COST, costs
