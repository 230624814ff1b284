"""What the trainer's non-finite guard costs per training step, against the update itself.

``python bench/nonfinite_check.py [--algo mmddpg] [--env reacher] [--updates 1000]``

The guard (``mmddpg_rl.trainer.FiniteGuard``) adds nothing to the update: at each
``log_every`` it checks the ``loss_*`` entries of the interval's stacked per-update logs
(the stack the interval means are computed from anyway), and before each checkpoint every
parameter once. This times, on the real networks and a real replay buffer:

- one update (``Learner.update``, what every step after the warm-up runs);
- ``check_losses`` on one interval's stacked logs (``--updates`` of them, the default
  ``log_every``);
- ``check_parameters`` (once per checkpoint, every ``checkpoint_every`` = 5000 steps);

and prints the guard's cost per step as a fraction of one update.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

import torch

from _timing import best, learner_for, timed_updates
from mmddpg_rl.trainer import Counters, FiniteGuard


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--algo", default="mmddpg")
    ap.add_argument("--env", default="reacher")
    ap.add_argument("--updates", type=int, default=1000, help="updates per logging interval")
    ap.add_argument("--checkpoint-every", type=int, default=5000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    learner, cfg, env = learner_for([f"algo={args.algo}", f"env={args.env}"], rows=2000)
    member = SimpleNamespace(cfg=cfg, ckpt_root=Path("."))
    guard = FiniteGuard(learner, [member], cfg)

    update, logs = timed_updates(learner, args.updates, warmup=50)
    stacked = torch.stack(logs)  # what _loop stacks for the interval means anyway
    losses, losses_med = best(lambda: guard.check_losses(stacked, 0), 50)
    params, params_med = best(lambda: guard.check_parameters(Counters(step=1)), 20)
    per_step = losses / args.updates + params / args.checkpoint_every
    print(f"{cfg.env.name}/{cfg.algo.name}, 1 thread, torch {torch.__version__}")
    print(f"update (mean of {args.updates}):             {update * 1e3:8.3f} ms")
    print(f"check_losses, one interval of {args.updates}:   {losses * 1e6:8.1f} µs "
          f"(median {losses_med * 1e6:.1f})")
    print(f"check_parameters, once per checkpoint: {params * 1e6:8.1f} µs "
          f"(median {params_med * 1e6:.1f})")
    print(f"guard per step: {per_step * 1e6:.3f} µs = {100 * per_step / update:.4f} % of one "
          "update")
    env.close()


if __name__ == "__main__":
    main()
