"""How long the attack protocol takes: P policies attacked together at one bound.

``python bench/attack_speed.py [--env reacher] [--policies 10] [--steps 2000]
[--learning-starts 500] [--episodes 20] [--bundle results/paper --algo ddpg]
[--width 256]``

Times ``evaluation.attack`` with P policies x 2 attacker seeds in one process (the default
protocol's layout), in three parts: the random phase (env steps only), the learning phase
(env step + one update per step) and the evaluation (three conditions). It prints each
rate and extrapolates to the default budget (20k steps, 5k random, 100 episodes), the
issue's target being all 10 policies of an (env, algo) attacked at one bound in under 15
minutes on 2 cores. Policies come from a results bundle when one is given (``--bundle``),
else freshly initialised actors (the same arithmetic). ``--width`` sets both attacker
hidden layers (default: the protocol's, ``AttackSettings.hidden``).
"""

from __future__ import annotations

import argparse
import time

import torch

from mmddpg_rl.evaluation.attack import AttackSettings, attack


def policies(env: str, count: int, bundle: str | None, algo: str):
    if bundle:
        from mmddpg_rl.bundle import load_user_actor

        return [load_user_actor(bundle, env, algo, seed)[0] for seed in range(count)]
    from mmddpg_rl.algorithms import user_actor_for
    from mmddpg_rl.config import AlgoConfig
    from mmddpg_rl.envs import make_env

    e = make_env(env, init_tracker=False)
    torch.manual_seed(0)
    return [user_actor_for(e, AlgoConfig(name="ddpg")) for _ in range(count)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="reacher")
    p.add_argument("--policies", type=int, default=10)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--learning-starts", type=int, default=500)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--bound", type=float, default=1.0)
    p.add_argument("--bundle", default=None)
    p.add_argument("--algo", default="ddpg")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--width", type=int, default=None, help="attacker hidden size")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    users = policies(args.env, args.policies, args.bundle, args.algo)
    marks = []

    def progress(step, cost):
        marks.append((step, time.perf_counter()))

    def timed(steps, starts, episodes):
        s = AttackSettings(steps=steps, learning_starts=starts, episodes=episodes,
                           hidden=(args.width,) * 2 if args.width else AttackSettings.hidden)
        t0 = time.perf_counter()
        attack(args.env, users, bound=args.bound, settings=s, progress=progress)
        return time.perf_counter() - t0

    # a run with learning, and the same with every step random: the difference is the updates
    total = timed(args.steps, args.learning_starts, args.episodes)
    random_only = timed(args.steps, args.steps - 1, args.episodes)
    no_eval = timed(args.steps, args.steps - 1, 1)
    eval_s = (random_only - no_eval) * args.episodes / max(args.episodes - 1, 1)
    random_step = (no_eval) / args.steps
    learn_step = (total - random_only) / max(args.steps - args.learning_starts, 1) + random_step
    full = 5000 * random_step + 15000 * learn_step + eval_s * 100 / args.episodes
    n = args.policies * 2
    print(f"{args.env}: {args.policies} policies x 2 attacker seeds = {n} instances, "
          f"{args.threads} thread(s), attacker width {args.width or AttackSettings.hidden[0]}")
    print(f"  random-phase step (all instances): {1e3 * random_step:.1f} ms")
    print(f"  learning step (env + update):      {1e3 * learn_step:.1f} ms")
    print(f"  evaluation, {args.episodes} episodes x 3 conditions: {eval_s:.1f} s")
    print(f"  default budget (20k steps, 5k random, 100 episodes), one bound: "
          f"{full / 60:.1f} min")


if __name__ == "__main__":
    main()
