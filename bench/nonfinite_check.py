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
from hydra import compose, initialize_config_dir
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from _timing import best, timed_updates
from mmddpg_rl.algorithms import get_algorithm
from mmddpg_rl.config import register_configs
from mmddpg_rl.envs import make_env
from mmddpg_rl.run_set import buffer_keys as _buffer_keys
from mmddpg_rl.trainer import Counters, FiniteGuard, Learner, _learning

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--algo", default="mmddpg")
    ap.add_argument("--env", default="reacher")
    ap.add_argument("--updates", type=int, default=1000, help="updates per logging interval")
    ap.add_argument("--checkpoint-every", type=int, default=5000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"algo={args.algo}", f"env={args.env}"])
    algo = get_algorithm(cfg.algo.name)
    torch.manual_seed(0)
    env = make_env(cfg.env.name, adversary_force=algo.uses_force, seed=0)
    parts = algo.build(cfg, env)
    loss, optimizer, updater = _learning(parts, cfg)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000), batch_size=cfg.batch_size)
    keys = _buffer_keys(env)
    buffer.extend(env.rollout(2000, break_when_any_done=False).select(*keys))
    learner = Learner(parts, optimizer, updater, buffer, keys, seeds=1,
                      device=torch.device("cpu"))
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
