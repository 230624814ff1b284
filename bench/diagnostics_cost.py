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
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from _timing import best, timed_updates
from mmddpg_rl.algorithms import get_algorithm
from mmddpg_rl.config import register_configs
from mmddpg_rl.envs import make_env
from mmddpg_rl.seed_batch import SeedBatchLoss, make_buffer, stack_parts
from mmddpg_rl.run_set import buffer_keys as _buffer_keys
from mmddpg_rl.trainer import Learner, _learning, interval_means, user_grad_norm

ROOT = Path(__file__).resolve().parent.parent


def learner_for(env_name: str, k: int) -> Learner:
    from dataclasses import replace

    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["algo=mmddpg", f"env={env_name}"])
    algo = get_algorithm("mmddpg")
    env = make_env(cfg.env.name, adversary_force=True, seed=list(range(k)) if k > 1 else 0,
                   **({"num_envs": k} if k > 1 else {}))
    spec = make_env(cfg.env.name, adversary_force=True, init_tracker=False)  # unbatched specs
    torch.manual_seed(0)
    if k == 1:
        parts = algo.build(cfg, spec)
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000),
                                        batch_size=cfg.batch_size)
    else:
        parts = stack_parts(algo.build(cfg, spec), [algo.build(cfg, spec) for _ in range(k)])
        buffer = make_buffer(10_000, cfg.batch_size, k)
    loss, optimizer, updater = _learning(parts, cfg)
    if k > 1:
        parts = replace(parts, loss=SeedBatchLoss(loss))
    keys = _buffer_keys(env)
    data = env.rollout(1000, break_when_any_done=False).select(*keys)
    buffer.extend(data if k == 1 else data.transpose(0, 1))
    env.close()
    return Learner(parts, optimizer, updater, buffer, keys, seeds=k, device=torch.device("cpu"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="reacher")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 5, 10])
    ap.add_argument("--updates", type=int, default=300, help="updates per logging interval")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"{args.env}/mmddpg, 1 thread, torch {torch.__version__}")
    for k in args.seeds:
        learner = learner_for(args.env, k)
        update, logs = timed_updates(learner, args.updates)
        params = learner.parts.groups["user"][0]
        norm = best(lambda: user_grad_norm(params, k), 200)[0]
        means = best(lambda: interval_means(logs), 5)[0] / args.updates
        print(f"K={k:2d}: update {update * 1e3:7.2f} ms | user_grad_norm {norm * 1e6:6.1f} µs "
              f"({100 * norm / update:.2f} %) | interval_means per step {means * 1e6:6.2f} µs "
              f"({100 * means / update:.3f} %)")


if __name__ == "__main__":
    main()
