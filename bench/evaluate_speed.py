"""Speed of the robustness evaluation suite against a naive Gymnasium loop (SPEC §4).

    python bench/evaluate_speed.py                 # both tasks, about 30 s on 2 cores
    python bench/evaluate_speed.py --env reacher --repeats 5 --processes 2

For each task, with the same randomly initialised user actor and the same torch threads:

- naive: one ``make_gym_env`` instance, one episode at a time, the policy called on a single
  observation every step (``run_reference_episode``);
- suite: ``evaluate`` on a subset of each protocol's episodes, end to end; its steps/s
  exclude the one-off setup, measured separately (``LockstepRunner`` of the same width);
  its physics runs on ``--physics-threads`` threads of MuJoCo's batch (default: all CPUs);
- suite xP (``--processes P``): P such evaluations at once in P processes (P policies
  evaluated side by side), aggregate env steps/s.

Each measurement is repeated and the fastest kept (the machine may be shared). The full
protocol time per policy is extrapolated from the measured setup time and steps/s.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time

import numpy as np
import torch

from mmddpg_rl.envs import USER_ACTION, make_gym_env, task_spec
from mmddpg_rl.evaluation import (
    DEFAULT_NUM_ENVS,
    PAPER_EPISODES,
    LockstepRunner,
    evaluate,
    plan_episodes,
    protocol_grid,
    run_reference_episode,
)
from mmddpg_rl.evaluation.physics import default_physics_threads
from mmddpg_rl.models import make_actor

#: Default subset: episodes per configuration (the full lockstep width, a few chunks).
SUBSET = {
    ("reacher", "disturbance"): 25,  # 20 configs -> 500 episodes, 25k steps
    ("reacher", "mismatch"): 20,  # 25 cells -> 500 episodes, 25k steps
    ("pusher", "disturbance"): 100,  # 3 configs -> 300 episodes, 30k steps
    ("pusher", "mismatch"): 12,  # 25 cells -> 300 episodes, 30k steps
}


def make_policy(env: str, seed: int = 0):
    gym_env = make_gym_env(task_spec(env))
    torch.manual_seed(seed)
    return make_actor(
        gym_env.observation_space.shape[0],
        torch.as_tensor(gym_env.action_space.low),
        torch.as_tensor(gym_env.action_space.high),
        out_key=USER_ACTION,
    )


def time_naive(env: str, episodes: int, threads: int) -> tuple[int, float]:
    """Env steps and seconds of ``episodes`` disturbance episodes, one at a time."""
    torch.set_num_threads(threads)
    task = task_spec(env)
    policy = make_policy(env)
    plan = plan_episodes(env, "disturbance", episodes=episodes)
    plan = plan.iloc[np.linspace(0, len(plan) - 1, episodes).astype(int)]  # spread over configs
    forces = plan[[c for c in plan.columns if c.startswith("force_")]].to_numpy()
    gym_env = make_gym_env(task)
    start = time.perf_counter()
    for seed, force in zip(plan["reset_seed"], forces):
        run_reference_episode(policy, task, int(seed), force, env=gym_env)
    return episodes * task.max_episode_steps, time.perf_counter() - start


def time_suite(env: str, protocol: str, episodes: int, num_envs: int, threads: int,
               physics_threads: int | None = None):
    """``(env steps, seconds end to end)`` of ``evaluate`` on ``episodes`` per configuration."""
    torch.set_num_threads(threads)
    policy = make_policy(env)
    steps = len(protocol_grid(env, protocol)) * episodes * task_spec(env).max_episode_steps
    start = time.perf_counter()
    evaluate(policy, env, protocol, episodes=episodes, num_envs=num_envs, progress=False,
             torch_threads=threads, physics_threads=physics_threads)
    return steps, time.perf_counter() - start


def time_setup(env: str, protocol: str, num_envs: int,
               physics_threads: int | None = None) -> float:
    start = time.perf_counter()
    LockstepRunner(task_spec(env), num_envs, adversary_force=protocol == "disturbance",
                   physics_threads=physics_threads).close()
    return time.perf_counter() - start


def _worker(args, barrier, queue):
    env, protocol, episodes, num_envs, threads, physics_threads = args
    torch.set_num_threads(threads)
    make_policy(env)  # imports and first-call costs before the barrier
    barrier.wait()
    steps, seconds = time_suite(env, protocol, episodes, num_envs, threads, physics_threads)
    queue.put((steps, time.perf_counter() - seconds, time.perf_counter()))


def time_parallel(env, protocol, episodes, num_envs, threads, processes, physics_threads=None):
    """Aggregate ``(env steps, seconds)`` of ``processes`` evaluations run side by side."""
    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(processes), ctx.Queue()
    procs = [
        ctx.Process(
            target=_worker,
            args=((env, protocol, episodes, num_envs, threads, physics_threads), barrier,
                  queue),
        )
        for _ in range(processes)
    ]
    for p in procs:
        p.start()
    results = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    steps = sum(r[0] for r in results)
    return steps, max(r[2] for r in results) - min(r[1] for r in results)


def _lockstep(n_episodes: int, num_envs: int) -> int:
    """The lockstep width ``evaluate`` uses for ``n_episodes`` (equal chunks)."""
    chunks = -(-n_episodes // num_envs)
    return -(-n_episodes // chunks)


def best(fn, repeats):
    runs = [fn() for _ in range(repeats)]
    return min(runs, key=lambda r: r[1] / r[0])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", choices=["reacher", "pusher", "both"], default="both")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--naive-episodes", type=int, default=20)
    parser.add_argument("--num-envs", type=int, default=DEFAULT_NUM_ENVS)
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--physics-threads", type=int, default=None,
                        help="threads of MuJoCo's batch in the suite (default: all CPUs)")
    parser.add_argument("--processes", type=int, default=1,
                        help="P > 1 adds a 'suite xP' row: P evaluations side by side in P "
                        "processes (about 10 s more per task)")
    parser.add_argument("--scale", type=float, default=1.0,
                        help="multiply the default subset of episodes")
    args = parser.parse_args(argv)
    envs = ["reacher", "pusher"] if args.env == "both" else [args.env]
    torch.set_num_threads(args.torch_threads)
    physics = args.physics_threads or default_physics_threads()
    print(f"torch {torch.__version__}, torch threads {args.torch_threads}, physics threads "
          f"{physics}, {os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f} at start")

    rows, extrapolated = [], []
    for env in envs:
        task = task_spec(env)
        naive_steps, naive_s = best(
            lambda: time_naive(env, args.naive_episodes, args.torch_threads), args.repeats
        )
        naive_rate = naive_steps / naive_s
        rows.append((env, "naive gym loop", "-", naive_steps, naive_s, 0.0, naive_rate, 1.0))
        for protocol in ("disturbance", "mismatch"):
            episodes = max(1, round(SUBSET[(env, protocol)] * args.scale))
            n_episodes = len(protocol_grid(env, protocol)) * episodes
            lockstep = _lockstep(n_episodes, args.num_envs)
            steps, seconds = best(
                lambda: time_suite(env, protocol, episodes, args.num_envs, args.torch_threads,
                                   args.physics_threads),
                args.repeats,
            )
            setup = min(time_setup(env, protocol, lockstep, args.physics_threads)
                        for _ in range(args.repeats))
            rate = steps / max(seconds - setup, 0.5 * seconds)
            rows.append((env, f"suite ({lockstep} envs)", protocol, steps, seconds, setup, rate,
                         rate / naive_rate))
            if args.processes > 1 and protocol == "disturbance":
                p_steps, p_s = best(
                    lambda: time_parallel(env, protocol, episodes, args.num_envs,
                                          args.torch_threads, args.processes,
                                          args.physics_threads),
                    args.repeats,
                )
                p_rate = p_steps / max(p_s - setup, 0.5 * p_s)
                rows.append((env, f"suite x{args.processes} processes", protocol, p_steps, p_s,
                             setup, p_rate, p_rate / naive_rate))
            full_episodes = len(protocol_grid(env, protocol)) * PAPER_EPISODES[protocol]
            full_steps = full_episodes * task.max_episode_steps
            full_lockstep = _lockstep(full_episodes, args.num_envs)
            full_setup = setup if full_lockstep == lockstep else min(
                time_setup(env, protocol, full_lockstep, args.physics_threads)
                for _ in range(args.repeats)
            )
            extrapolated.append(
                (env, protocol, full_episodes, full_steps, full_setup + full_steps / rate,
                 full_steps / naive_rate)
            )

    print()
    print(f"{'env':8} {'mode':22} {'protocol':12} {'env steps':>9} {'total s':>7} "
          f"{'setup s':>7} {'steps/s':>8} {'x naive':>7}")
    for env, mode, protocol, steps, seconds, setup, rate, ratio in rows:
        print(f"{env:8} {mode:22} {protocol:12} {steps:9d} {seconds:7.2f} {setup:7.2f} "
              f"{rate:8.0f} {ratio:7.2f}")
    print("(suite steps/s exclude the one-off env setup; x naive = suite steps/s over naive)")
    print("\nfull protocol per policy (paper episode counts), extrapolated, one process:")
    print(f"{'env':8} {'protocol':12} {'episodes':>8} {'env steps':>9} {'suite s':>8} "
          f"{'naive s':>8} {'x naive':>7}")
    totals = {}
    for env, protocol, episodes, steps, suite_s, naive_s in extrapolated:
        print(f"{env:8} {protocol:12} {episodes:8d} {steps:9d} {suite_s:8.1f} {naive_s:8.1f} "
              f"{naive_s / suite_s:7.2f}")
        t = totals.setdefault(env, [0.0, 0.0])
        t[0] += suite_s
        t[1] += naive_s
    for env, (suite_s, naive_s) in totals.items():
        print(f"{env:8} {'both':12} {'':8} {'':9} {suite_s:8.1f} {naive_s:8.1f} "
              f"{naive_s / suite_s:7.2f}")
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end (2 cores: above ~0.5 other work "
          "on the machine slows these numbers down)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
