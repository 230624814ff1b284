"""Timing helpers shared by the small benches (no monkeypatching, plain perf_counter)."""

from __future__ import annotations

import shutil
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def compose(overrides: list[str]):
    """``conf/train.yaml`` composed with ``overrides``, as ``recipes/train.py`` composes it."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from mmddpg_rl.config_store import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return hydra_compose("train", overrides=overrides)


def best(fn, repeats: int) -> tuple[float, float]:
    """(fastest, median) seconds of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times), statistics.median(times)


def timed_updates(learner, updates: int, warmup: int = 20) -> tuple[float, list]:
    """Mean seconds of one ``learner.update`` over ``updates`` (after ``warmup``), and the
    updates' outputs (what the training loop stacks per logging interval)."""
    for i in range(warmup):
        learner.update(i)
    logs = []
    t = time.perf_counter()
    for i in range(updates):
        logs.append(learner.update(i))
    return (time.perf_counter() - t) / updates, logs


def learner_for(overrides: list[str], seeds: int = 1, rows: int = 1000):
    """``(learner, cfg, env)``: the trainer's own ``Learner`` for ``overrides`` (one run, or
    ``seeds`` seeds trained together), built through the run set as training builds it, its
    replay buffer (10k rows) holding ``rows`` random env steps per seed."""
    import torch

    from mmddpg_rl.algorithms import get_algorithm
    from mmddpg_rl.run_set import buffer_keys, run_set
    from mmddpg_rl.trainer import Learner
    from mmddpg_rl.update import learning

    cfg = compose(["buffer_size=10000", *overrides,
                   *([f"seeds={list(range(seeds))}"] if seeds > 1 else [])])
    runs, device = run_set(cfg), torch.device("cpu")
    env, parts = runs.build(get_algorithm(cfg.algo.name), device)
    loss, optimizer, updater = learning(parts, cfg.algo)
    buffer = runs.make_buffer(device)
    runs.restore(loss, optimizer, buffer, env)
    keys = buffer_keys(env)
    data = env.rollout(rows, break_when_any_done=False).select(*keys).reshape(seeds, rows)
    for t in range(rows):
        runs.store(buffer, data[:, t])
    learner = Learner(runs, runs.learning_parts(parts), optimizer, updater, buffer, keys,
                      device=device)
    return learner, cfg, env


# --------------------------------------------------------------------------- our trainer
class Stores:
    """Fresh SQLite MLflow stores: migrate one template once, copy it per run."""

    def __init__(self, root: Path):
        from mlflow.tracking import MlflowClient

        self.root = root
        self.template = root / "template.db"
        MlflowClient(tracking_uri=f"sqlite:///{self.template}").search_experiments()
        self.n = 0

    def new(self) -> tuple[str, Path]:
        self.n += 1
        d = self.root / f"run{self.n}"
        d.mkdir()
        shutil.copyfile(self.template, d / "mlflow.db")
        return f"sqlite:///{d / 'mlflow.db'}", d


def plan(learning_starts: int, window: int, repeats: int) -> int:
    """total_steps: the first window boundary at or after L, then ``repeats`` windows."""
    first = -(-learning_starts // window) * window
    return first + repeats * window


def ours_overrides(env, algo, uri, directory, *, learning_starts, window, repeats, threads,
                   seed=0, extra=()) -> list[str]:
    values = dict(total_steps=plan(learning_starts, window, repeats),
                  learning_starts=learning_starts, log_every=window,
                  checkpoint_every=10**9, batch_size=128, buffer_size=1_000_000,
                  updates_per_step=1, torch_threads=threads, progress="none", seed=seed)
    return [f"env={env}", f"algo={algo}", *(f"{k}={v}" for k, v in values.items()),
            "algo.actor_hidden=[256,256]", "algo.critic_hidden=[256,256]",
            f"mlflow.tracking_uri={uri}", f"checkpoint_dir={directory / 'ck'}", *extra]
