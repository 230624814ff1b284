"""What the normaliser diagnostics cost per training step, against the update itself.

``python bench/diagnostics_cost.py [--env reacher] [--seeds 1 5 10] [--updates 300]``

The diagnostics of issue 14 (MMDDPG's ``M2_nonpositive`` beside ``M1_nonpositive``, the
user's gradient norm after each update, and its per-interval median / max) are on by
default. This times, on MMDDPG's real networks and replay buffer, one run and K seeds
trained together:

- one update (``Learner.update``, gradient norm included);
- ``user_grad_norm`` alone, on the gradients the update left;
- ``interval_means`` on one logging interval's ``--updates`` stacked update outputs
  (once per ``log_every`` steps), per step;

and prints both as a fraction of one update.
"""

from __future__ import annotations

import argparse

import torch

from _timing import best, learner_for, timed_updates
from mmddpg_rl.trainer import interval_means, user_grad_norm


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="reacher")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 5, 10])
    ap.add_argument("--updates", type=int, default=300, help="updates per logging interval")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"{args.env}/mmddpg, 1 thread, torch {torch.__version__}")
    for k in args.seeds:
        learner, _, env = learner_for(["algo=mmddpg", f"env={args.env}"], k)
        env.close()
        update, logs = timed_updates(learner, args.updates)
        params = learner.parts.groups["user"][0]
        norm = best(lambda: user_grad_norm(params, k), 200)[0]
        means = best(lambda: interval_means(logs), 5)[0] / args.updates
        print(f"K={k:2d}: update {update * 1e3:7.2f} ms | user_grad_norm {norm * 1e6:6.1f} µs "
              f"({100 * norm / update:.2f} %) | interval_means per step {means * 1e6:6.2f} µs "
              f"({100 * means / update:.3f} %)")


if __name__ == "__main__":
    main()
