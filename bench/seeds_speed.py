"""Seeds trained together vs one run, and vs ten SB3 DDPG runs two at a time.

    python bench/seeds_speed.py                         # reacher, ddpg + mmddpg, K = 10
    python bench/seeds_speed.py --envs reacher pusher --algos ddpg mmddpg rarl --seeds 10
    python bench/seeds_speed.py --threads 1 2 --markdown docs/seeds_table.md

Measured in one invocation, interleaved, at batch 128, [256, 256] networks, one update per
env step, after ``learning_starts`` (timed windows, median):

- **one run**: ``recipes/train.py``'s ``train`` for one seed, 1 torch thread (steps/s);
- **K together, T threads**: ``train`` with ``seeds=[0..K-1]``: env steps/s of the batch
  times K = aggregate seed-steps/s;
- **2 batches**: two such batches at once in two processes, one thread each (what the
  study does with ``jobs=2``: two (env, algo) batches side by side): summed seed-steps/s;
- **SB3 ×2**: two SB3 DDPG processes at once, one thread each (the best a user can do with
  a peer library on 2 cores when running ten seeds two at a time): the sum of their
  steps/s. Ten such runs take 5 rounds of this rate.

Ratios: K together / one run, and K together / SB3 ×2. The extrapolated wall time of ten
seeds × 100k steps is printed for each way of running them.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_speed as ts  # noqa: E402


def run_batch(env, algo, stores, *, seeds, threads, learning_starts, window, repeats, extra=()):
    """Aggregate seed-steps/s per steady-state window of K seeds trained together."""
    from mlflow.tracking import MlflowClient

    from mmddpg_rl.trainer import train_seeds

    uri, directory = stores.new()
    overrides = ts.ours_overrides(env, algo, uri, directory, learning_starts=learning_starts,
                                  window=window, repeats=repeats, threads=threads, extra=extra)
    overrides.append("seeds=[" + ",".join(map(str, range(seeds))) + "]")
    run_ids = train_seeds(ts.compose(overrides))
    hist = MlflowClient(tracking_uri=uri).get_metric_history(run_ids[0],
                                                             "train/steps_per_second")
    return [m.value * seeds for m in sorted(hist, key=lambda m: m.step)
            if m.step - window >= learning_starts]


def _batch_worker(args):
    env, algo, seeds, kw = args
    import tempfile as _tf

    with _tf.TemporaryDirectory(prefix="seeds_pair_") as tmp:
        return run_batch(env, algo, ts.Stores(Path(tmp)), seeds=seeds, threads=1, **kw)


def run_batch_pair(env, algo, seeds, **kw):
    """Two batches of K seeds at once, one process and one thread each: summed medians."""
    with mp.get_context("spawn").Pool(2) as pool:
        rates = pool.map(_batch_worker, [(env, algo, seeds, kw)] * 2)
    return float(sum(np.median(r) for r in rates))


def _sb3_worker(args):
    env, kw = args
    return ts.run_sb3(env, **kw)


def run_sb3_pair(env, **kw):
    """Two SB3 processes at once, one thread each: their summed median steps/s."""
    with mp.get_context("spawn").Pool(2) as pool:
        rates = pool.map(_sb3_worker, [(env, {**kw, "threads": 1, "seed": s}) for s in (0, 1)])
    return float(sum(np.median(r) for r in rates)), rates


def hours(total_seed_steps: float, rate: float) -> float:
    return total_seed_steps / rate / 3600


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", nargs="+", choices=ts.ENVS, default=["reacher"])
    ap.add_argument("--algos", nargs="+", choices=ts.ALGOS, default=["ddpg", "mmddpg"])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                    help="torch threads of the batched run (each measured)")
    ap.add_argument("--window", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--learning-starts", type=int, default=300)
    ap.add_argument("--no-sb3", action="store_true")
    ap.add_argument("--no-pair", action="store_true", help="skip the two-batches column")
    ap.add_argument("--markdown", type=Path)
    ap.add_argument("--matmul-precision", choices=["highest", "medium"], default="highest",
                    help="our runs' matmul_precision (medium: bfloat16 matmuls where the CPU "
                         "has them; SB3 stays float32)")
    args = ap.parse_args(argv)
    os.environ.setdefault("RL_WARNINGS", "0")
    import logging

    import mlflow  # noqa: F401
    import torchrl  # noqa: F401

    for name in ("torchrl", "mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)
    info = ts.machine_info(1)
    head = (f"{info['date']}  {info['nproc']} cpus ({info['cpu']}, {info['capability']}), "
            f"torch {info['torch']}, torchrl {info['torchrl']}, SB3 {info['sb3']}, "
            f"commit {info['commit']}; K = {args.seeds}; ours at matmul_precision="
            f"{args.matmul_precision}")
    print(head, flush=True)
    kw = dict(learning_starts=args.learning_starts, window=args.window, repeats=args.repeats)
    ours = dict(kw, extra=[f"matmul_precision={args.matmul_precision}"])
    rows = []
    with tempfile.TemporaryDirectory(prefix="seeds_speed_") as tmp:
        stores = ts.Stores(Path(tmp))
        for env in args.envs:
            sb3 = None
            if not args.no_sb3:
                t = time.perf_counter()
                sb3, _ = run_sb3_pair(env, **kw)
                print(f"  {env} SB3 DDPG x2 processes: {sb3:.0f} steps/s together "
                      f"({time.perf_counter() - t:.0f} s, load {ts.load()})", flush=True)
            for algo in args.algos:
                t = time.perf_counter()
                one = float(np.median(ts.run_ours(env, algo, stores, threads=1, **ours)))
                torch.set_num_threads(1)
                batch = {}
                for threads in args.threads:
                    batch[threads] = float(np.median(run_batch(
                        env, algo, stores, seeds=args.seeds, threads=threads, **ours)))
                    torch.set_num_threads(1)
                pair = None if args.no_pair else run_batch_pair(env, algo, args.seeds, **ours)
                if pair is not None:
                    batch["2 batches"] = pair
                best_t = max(batch, key=batch.get)
                rows.append((env, algo, one, batch, best_t, sb3))
                print(f"  {env} {algo}: one run {one:.0f} steps/s; together " +
                      ", ".join(f"{t}: {r:.0f}" for t, r in batch.items()) +
                      f" seed-steps/s ({time.perf_counter() - t:.0f} s, load {ts.load()})",
                      flush=True)
    total = 10 * 100_000
    columns = [*args.threads, *([] if args.no_pair else ["2 batches"])]
    header = ["env", "algo", "one run (1 thr) steps/s",
              *(f"{args.seeds} together, {t} thr" if t != "2 batches"
                else f"2 x {args.seeds} together, 1 thr each" for t in columns),
              "best together / one run", "SB3 DDPG x2 procs", "best together / SB3 x2",
              "10 x 100k: one at a time", "10 x 100k: together", "10 x 100k: SB3 x2"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for env, algo, one, batch, best_t, sb3 in rows:
        best = batch[best_t]
        lines.append("| " + " | ".join([
            env, algo, f"{one:.0f}", *(f"{batch[t]:.0f}" for t in columns),
            f"{best / one:.2f}x", f"{sb3:.0f}" if sb3 else "-",
            f"{best / sb3:.2f}x" if sb3 else "-",
            f"{hours(total, one):.1f} h", f"{hours(total, best):.1f} h",
            f"{hours(total, sb3):.1f} h" if sb3 and algo == "ddpg" else "-",
        ]) + " |")
    text = "\n".join([head + "  ", "", *lines])
    print("\n" + text)
    if args.markdown:
        args.markdown.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
