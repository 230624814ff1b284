"""Env steps/s of the two-player channel (``TwoPlayerForce``) over TorchRL's ``GymWrapper``
(``make_transform_env``) and over the project's ``MujocoBatchEnv`` (``make_env``, what
training runs on), one env, random actions.

    python bench/transform_speed.py                       # Reacher, ~1 min on 2 cores
    python bench/transform_speed.py --env pusher --steps 5000 --repeats 5

Both paths are built as training builds them (``InitTracker`` on, the adversary channel on)
and stepped the way the collector steps them, ``step_and_maybe_reset`` on actions drawn
beforehand (uniform in the action box, forces uniform in ±bound), so only the env is timed.
``rollout`` additionally times ``env.rollout(..., break_when_any_done=False)`` with TorchRL's
random policy (``rand_action`` from the specs each step). A bare Gymnasium loop
(``make_gym_env`` + ``ForceDisturbance.step``, its own time limit) is the floor. Each number
is the fastest of ``--repeats`` (the machine may be shared); 1 torch thread.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best  # noqa: E402

from mmddpg_rl.envs import ADVERSARY_ACTION, USER_ACTION, make_env, make_gym_env, task_spec
from mmddpg_rl.envs.transform import make_transform_env


def draws(task, steps: int, seed: int = 0):
    box = make_gym_env(task).action_space
    rng = np.random.default_rng(seed)
    user = torch.as_tensor(rng.uniform(box.low, box.high, (steps, box.shape[0])),
                           dtype=torch.float32)
    force = torch.as_tensor(rng.uniform(-task.force_bound, task.force_bound,
                                        (steps, task.force_dim)), dtype=torch.float32)
    return user, force


def collector_loop(env, user, force):
    def run():
        td = env.reset()
        for t in range(len(user)):
            td.set(USER_ACTION, user[t])
            td.set(ADVERSARY_ACTION, force[t])
            _, td = env.step_and_maybe_reset(td)
    return run


def rollout(env, steps):
    return lambda: env.rollout(steps, break_when_any_done=False)


def gym_loop(task, user, force):
    env = make_gym_env(task)
    u, f = user.numpy(), force.numpy()

    def run():
        env.reset(seed=0)
        for t in range(len(u)):
            _, _, term, _, _ = env.step(u[t], f[t])
            if term or (t + 1) % task.max_episode_steps == 0:
                env.reset()
    return run


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="reacher")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    task = task_spec(args.env)
    user, force = draws(task, args.steps)
    envs = {"TwoPlayerForce over MujocoBatchEnv (make_env)": make_env(task, seed=0),
            "TwoPlayerForce over GymWrapper (make_transform_env)": make_transform_env(task, seed=0)}
    # the paths take turns within each repeat, so a change of load hits both alike
    fns = {name: (collector_loop(env, user, force), rollout(env, args.steps))
           for name, env in envs.items()}
    fns["floor"] = (gym_loop(task, user, force), None)
    fastest = {k: [float("inf"), float("inf")] for k in fns}
    for _ in range(args.repeats):
        for name, pair in fns.items():
            for i, fn in enumerate(pair):
                if fn is not None:
                    fastest[name][i] = min(fastest[name][i], best(fn, 1)[0])
    rows = [(name, args.steps / fastest[name][0], args.steps / fastest[name][1])
            for name in envs]
    floor = args.steps / fastest["floor"][0]
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {task.gym_id}, {args.steps} steps x "
          f"{args.repeats} repeats (fastest), 1 env, 1 torch thread, python "
          f"{platform.python_version()}, torch {torch.__version__}")
    print("| path | step_and_maybe_reset steps/s | rollout (rand_action) steps/s |")
    print("|---|---|---|")
    for name, s, r in rows:
        print(f"| {name} | {s:.0f} | {r:.0f} |")
    print(f"| bare Gymnasium loop (make_gym_env) | {floor:.0f} | – |")
    base = rows[0]
    for name, s, r in rows[1:]:
        print(f"{name} / {base[0]}: step {s / base[1]:.2f}x, rollout {r / base[2]:.2f}x")


if __name__ == "__main__":
    main()
