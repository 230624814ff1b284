"""MMDDPG's update with its actor phase in one pass of Q1 against two, in one process.

``python bench/one_pass_speed.py [--env reacher] [--seeds 1 10] [--updates 200] [--repeats 5]``

Builds the trainer's own ``Learner`` (``_timing.learner_for``: the real networks at Table II
sizes, batch 128, a replay buffer of random steps) once per seed count, then times blocks of
``--updates`` full updates (``Learner.update``: critic phase, actor phase, Adam, soft update)
alternating ``FractionalMinimaxLoss.one_pass`` True / False, ``--repeats`` blocks each, so a
change in the machine's load hits both alike. Also times the actor phase alone (forward +
backward of ``loss_user + loss_adversary`` on one fixed minibatch). Prints medians and the
ratio two-pass / one-pass, and checks on that minibatch that both give the same gradients.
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
    ap.add_argument("--env", default="reacher")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--updates", type=int, default=200, help="updates per timed block")
    ap.add_argument("--repeats", type=int, default=5, help="blocks per variant, interleaved")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    os.environ.setdefault("RL_WARNINGS", "0")
    torch.set_num_threads(args.threads)
    print(f"{args.env}/mmddpg, {args.threads} thread(s), torch {torch.__version__}, "
          f"load average {os.getloadavg()[0]:.2f} at start", flush=True)
    for k in args.seeds:
        learner, _, env = learner_for(["algo=mmddpg", f"env={args.env}"], k)
        env.close()
        loss = template(learner.parts.loss)
        torch.manual_seed(0)
        batch = learner.runs.sample(learner.buffer)
        same = all(torch.equal(a, b) for a, b in zip(actor_phase(learner, batch, True),
                                                     actor_phase(learner, batch, False)))
        times = {True: [], False: []}
        phase = {True: [], False: []}
        for variant in (True, False):  # warm-up
            loss.one_pass = variant
            block(learner.update, 20)
        for _ in range(args.repeats):
            for variant in (True, False):
                loss.one_pass = variant
                times[variant].append(block(learner.update, args.updates))
                phase[variant].append(block(lambda i: actor_phase(learner, batch, variant),
                                            args.updates // 2))
        loss.one_pass = True
        one, two = (statistics.median(times[v]) for v in (True, False))
        p_one, p_two = (statistics.median(phase[v]) for v in (True, False))
        print(f"K={k:2d}: update one pass {one * 1e3:.2f} ms, two passes {two * 1e3:.2f} ms "
              f"(two / one {two / one:.3f}; per block one {min(times[True]) * 1e3:.2f}-"
              f"{max(times[True]) * 1e3:.2f}, two {min(times[False]) * 1e3:.2f}-"
              f"{max(times[False]) * 1e3:.2f}) | actor phase fwd+bwd one {p_one * 1e3:.2f} ms, "
              f"two {p_two * 1e3:.2f} ms (two / one {p_two / p_one:.3f}) | gradients "
              f"{'bitwise equal' if same else 'DIFFER'}; load {os.getloadavg()[0]:.2f}",
              flush=True)


if __name__ == "__main__":
    main()
