"""Timing helpers shared by the small benches (no monkeypatching, plain perf_counter)."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def compose(overrides: list[str]):
    """``conf/train.yaml`` composed with ``overrides``, as ``recipes/train.py`` composes it."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from mmddpg_rl.config import register_configs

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
