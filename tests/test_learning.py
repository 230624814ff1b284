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

The budgets come from the costs below, of the checkpoints every 1k steps of seeds 0, 1, 2
(batches: seeds 0+1 and 2+3), 2-core AMD EPYC, 2026-12-25, zero action 9.13 (bars: 0.9x =
8.22, 0.97x = 8.86, 0.92x = 8.40). A CPU that rounds differently plays another trajectory,
as another seed does, so a budget is only safe where every seed measured passes, not only
the test's seed 0. MMDDPG 3k (a batch of two; 4k alone since, below), DDPG 4k, NR-DDPG 6k
and RARL 2k are the smallest budgets at which every seed passes by 10 % or more (issue 34:
the suite in 15 minutes; they were 5k, 5k, 8k and 3k).

| algo | 2k | 3k | 4k | 5k | 6k | 8k |
|---|---|---|---|---|---|---|
| MMDDPG batches, max / mean | 8.31 / 7.44, 9.60 / 8.41 | 7.45 / 7.11, 7.13 / 6.78 | 6.99 / 6.89, 7.02 / 6.69 | 7.07 / 6.94, 7.01 / 6.96 | | |
| DDPG batch 0+1, mean | 7.46 | 7.70 | 6.87 | 7.00 | | |
| PR-DDPG | 7.61, 9.54, 7.44 | 7.95, 7.97, 7.58 | 8.11, 8.17, 7.42 | 8.05, 7.02, 7.42 | 7.65, 7.07, 7.58 | |
| NR-DDPG | 8.21, 8.67, 8.74 | 7.51, 9.70, 7.45 | 7.50, 8.50, 7.06 | 9.38, 8.28, 6.86 | 7.77, 7.36, 6.61 | 5.99, 6.43, 7.02 |
| TD3 | 9.22, 8.23, 9.13 | 7.73, 7.71, 8.32 | 7.18, 7.72, 8.54 | 6.81, 8.51, 7.86 | 6.72, 7.78, 7.82 | |
| RARL (bar 17.2) | 7.81, 8.57 | 6.93, 8.12 | | | | |
| MMDDPG lone, seeds 0-3 | 7.56, 7.38, 8.23, 9.00 | 6.98, 7.33, 7.03, 7.92 | 7.04, 7.54, 6.96, 6.79 | | | |

Default MMDDPG is trained alone since (a lone run costs ~55 s of a worker, the batch of two
~80-95 s; the batch path is held to lone runs' updates by tests/test_seed_batch.py and learns
in the DDPG batch test here): at 4k every seed of 0-3 passes 0.92x the zero action (8.40) by
10 % or more, at 3k seed 3 by 6 % only (the lone row, 2026-12-25, 14th sitting).

The untrained actors (the 1k checkpoints) cost 8.87, 8.19 and 12.26 (seed 3: 9.80): a bar
near the zero action's tells a trained policy from an untrained one by a few per cent only.
PR-DDPG and TD3 keep 5k, where seed 0 passes (PR-DDPG by 2 %, TD3 by 17 %): PR-DDPG passes on every seed
at every budget but never by 10 % on all three, and TD3 fails on seed 1 at 5k and on seed 2
at 3k-4k; only 6k passes all three, a longer run than the suite's.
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


# NR-DDPG gets 6k steps: at 5k its seed-0 policy sits on the edge, and which side depends on
# the CPU's float rounding (8.4 on the Xeon host, 9.38 on a 2-core AMD EPYC, worse than the
# zero action's 9.13 there); at 6k seeds 0-2 cost 7.77, 7.36, 6.61 on the EPYC (table above)
# DDPG learns in test_seeds_trained_together_learn_like_lone_runs: a batch member's update
# is its lone run's (test_seed_batch), and the lone loop is held to its bar by the other
# algorithms here, so a lone DDPG run (51 s of the suite) would test nothing new
@pytest.mark.parametrize("algo,extra,ratio,steps", [
    ("pr_ddpg", [], 0.9, 5000),
    ("nr_ddpg", [], 0.97, 6000),
    ("td3", [], 0.9, 5000),
])
def test_learns_to_beat_the_zero_action(tmp_path, store, zero_action_cost, algo, extra, ratio,
                                        steps):
    assert 8.5 < zero_action_cost < 10.5  # SPEC §6: 9.8 over its own episodes
    cost = learn(tmp_path, store, algo, steps, *extra)
    print(f"{algo} {extra}: {cost:.2f} after {steps} steps; zero action {zero_action_cost:.2f}")
    assert cost < ratio * zero_action_cost, (cost, zero_action_cost)


# MMDDPG is held to a stronger bar, 0.92x the zero action's, by
# test_default_mmddpg_learns_to_beat_the_zero_action (4k steps), which also checks this one
@pytest.mark.parametrize("algo", ["rarl"])
def test_adversarial_training_stays_far_below_random(tmp_path, store, algo):
    cost = learn(tmp_path, store, algo, 2000)
    print(f"{algo}: {cost:.2f} after 2000 steps")
    assert cost < 0.5 * RANDOM_POLICY_COST, cost


def _batch_costs(tmp_path, store, algo, steps, seeds="[0,1]"):
    from mmddpg_rl.trainer import train_seeds

    run_ids = train_seeds(compose([f"algo={algo}", "env=reacher", f"seeds={seeds}", *tiny_overrides(
        tmp_path, store, total_steps=steps, learning_starts=1000, batch_size=128,
        buffer_size=100_000, checkpoint_every=100_000, log_every=1000)]))
    costs = []
    for run_id in run_ids:
        actor, _ = load_user_policy(tmp_path / "ck" / run_id)
        costs.append(float(nominal_cost(actor, "reacher", episodes=EPISODES, seed=EVAL_SEED).mean()))
    return costs


def test_default_mmddpg_learns_to_beat_the_zero_action(tmp_path, store, zero_action_cost):
    """Default MMDDPG, 4k steps alone: clearly below the zero action, far below random."""
    cost = learn(tmp_path, store, "mmddpg", 4000)
    print(f"default mmddpg: {cost:.2f} after 4000 steps; zero {zero_action_cost:.2f}")
    assert cost < 0.92 * zero_action_cost, (cost, zero_action_cost)
    assert cost < 0.5 * RANDOM_POLICY_COST, cost  # adversarial training, far below random


def test_seeds_trained_together_learn_like_lone_runs(tmp_path, store, zero_action_cost):
    """A batch of two DDPG seeds learns as lone runs do at the same budget (4k steps here).

    Seeds differ a lot at 5k steps: lone DDPG runs measured 6.5 / 9.5 / 7.5 (seeds 0 / 1 / 2)
    and the two seeds of this batch 7.85 / 6.87, against 9.1 for the zero action. So the bar is
    on the batch's mean (lone seeds 0-2: 7.85), with each seed far below random.
    """
    costs = _batch_costs(tmp_path, store, "ddpg", 4000)
    print(f"ddpg seeds 0, 1 of a batch: {costs} after 4000 steps; zero {zero_action_cost:.2f}")
    assert sum(costs) / len(costs) < 0.9 * zero_action_cost, (costs, zero_action_cost)
    assert max(costs) < 0.5 * RANDOM_POLICY_COST, costs
