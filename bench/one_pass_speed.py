"""MMDDPG's update with its actor phase in one pass of Q1 against two, in one process.

``python bench/one_pass_speed.py [--envs reacher pusher] [--seeds 1 10] [--updates 10] [--repeats 30]``

Builds the trainer's own ``Learner`` (``_timing.learner_for``: the real networks at Table II
sizes, batch 128, a replay buffer of random steps) once per seed count, then times short blocks of
``--updates`` full updates (``Learner.update``: critic phase, actor phase, Adam, soft update)
and of the actor phase alone (forward + backward of ``loss_user + loss_adversary`` on one
fixed minibatch), ``FractionalMinimaxLoss.one_pass`` True and False taking turns in ABBA
order, ``--repeats`` blocks each, so a change in the machine's load hits both alike. Prints
the fastest and the median block of each and the ratios two-pass / one-pass (on a shared
machine the fastest blocks are the ones least disturbed), and checks on that minibatch that
both give the same gradients.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import learner_for  # noqa: E402


def template(loss):
    """The ``FractionalMinimaxLoss`` (a seed batch wraps it)."""
    return loss if hasattr(loss, "one_pass") else loss.loss


def actor_phase(learner, batch, one_pass: bool):
    template(learner.parts.loss).one_pass = one_pass
    learner.optimizer.zero_grad(set_to_none=True)
    out = learner.parts.loss.actor_losses(batch)
    (out["loss_user"] + out["loss_adversary"]).sum().backward()
    return [p.grad.clone() for g in learner.optimizer.param_groups for p in g["params"]
            if p.grad is not None]


def block(fn, n: int) -> float:
    t = time.perf_counter()
    for i in range(n):
        fn(i)
    return (time.perf_counter() - t) / n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", nargs="+", default=["reacher", "pusher"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--updates", type=int, default=10, help="updates per timed block")
    ap.add_argument("--repeats", type=int, default=30, help="blocks per variant, interleaved")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    os.environ.setdefault("RL_WARNINGS", "0")
    torch.set_num_threads(args.threads)
    print(f"mmddpg, {args.threads} thread(s), torch {torch.__version__}, load average "
          f"{os.getloadavg()[0]:.2f} at start", flush=True)
    for env_name, k in [(e, k) for e in args.envs for k in args.seeds]:
        learner, _, env = learner_for(["algo=mmddpg", f"env={env_name}"], k)
        env.close()
        loss = template(learner.parts.loss)
        torch.manual_seed(0)
        batch = learner.runs.sample(learner.buffer)
        same = all(torch.equal(a, b) for a, b in zip(actor_phase(learner, batch, True),
                                                     actor_phase(learner, batch, False)))
        update = {True: [], False: []}
        phase = {True: [], False: []}
        for variant in (True, False):  # warm-up
            loss.one_pass = variant
            block(learner.update, 5)
        for r in range(args.repeats):
            for variant in ((True, False) if r % 2 else (False, True)):  # ABBA
                loss.one_pass = variant
                update[variant].append(block(learner.update, args.updates))
                phase[variant].append(block(lambda i: actor_phase(learner, batch, variant),
                                            args.updates))
        loss.one_pass = True

        def line(name, t):
            lo = {v: min(t[v]) * 1e3 for v in t}
            med = {v: statistics.median(t[v]) * 1e3 for v in t}
            return (f"{name}: one pass {lo[True]:.2f} / {med[True]:.2f} ms, two passes "
                    f"{lo[False]:.2f} / {med[False]:.2f} ms (fastest / median block), two / "
                    f"one {lo[False] / lo[True]:.3f} / {med[False] / med[True]:.3f}")

        print(f"{env_name} K={k}: {line('update', update)} | {line('actor phase', phase)} | "
              f"gradients {'bitwise equal' if same else 'DIFFER'}; load "
              f"{os.getloadavg()[0]:.2f}", flush=True)


if __name__ == "__main__":
    main()
