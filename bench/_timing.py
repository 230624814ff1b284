"""Timing helpers shared by the small benches (no monkeypatching, plain perf_counter)."""

from __future__ import annotations

import statistics
import time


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
