"""Where one steady-state step of ``mmddpg_rl.trainer.train`` spends its time.

Run through ``python bench/train_speed.py --profile [--envs reacher] [--algos ddpg mmddpg]``.
Nothing in the project is edited: for the duration of one ``train()`` call this module
wraps, at runtime, the library callables the loop goes through (TorchRL, TensorDict, the
env, the losses) with perf-counter timers, and switches them on only for ``steps`` steps
once learning has run for ``warmup`` updates, through the trainer's explicit loop hook
(``train(cfg, hook=...)``: once per env step, and around each gradient step).

Each timed region records its time *exclusive* of the timed regions it calls, under its
call path (``collector > rollout > policy > MLP``), so the regions add up to the measured
step time; what no region covers is the loop's own glue. Generic helpers (``Tensor.item``,
``TensorDict.select/detach``) are timed only when the loop calls them directly.

Two more passes over the same window: ``cProfile`` (Python's own time per package; its
per-call overhead inflates Python-heavy code, so read it as proportions) and
``torch.profiler`` for the number of ATen ops a step dispatches, against the plain reference's.
"""

from __future__ import annotations

import cProfile
import functools
import inspect
import io
import pstats
import time
from collections import defaultdict
from pathlib import Path

import torch

import _plain
from _timing import Stores, compose, ours_overrides

ROOT = Path(__file__).resolve().parent.parent


class Timers:
    def __init__(self):
        self.active = False
        self.stack: list[list] = []  # [name, child seconds]
        self.excl: dict[tuple, float] = defaultdict(float)
        self.calls: dict[tuple, int] = defaultdict(int)
        self._patches: list = []

    def _enter(self, name):
        self.stack.append([name, 0.0])

    def _exit(self, dt):
        name, child = self.stack.pop()
        path = tuple(n for n, _ in self.stack) + (name,)
        self.excl[path] += dt - child
        self.calls[path] += 1
        if self.stack:
            self.stack[-1][1] += dt

    def patch(self, owner, attr: str, name: str, *, top_level_only: bool = False) -> None:
        raw = owner.__dict__.get(attr, None)
        orig = getattr(owner, attr)
        timers = self

        if inspect.isgeneratorfunction(inspect.unwrap(orig)):
            @functools.wraps(orig)
            def wrapper(*args, **kwargs):
                gen = orig(*args, **kwargs)
                while True:
                    if not timers.active:
                        try:
                            item = next(gen)
                        except StopIteration:
                            return
                    else:
                        timers._enter(name)
                        t0 = time.perf_counter()
                        try:
                            item = next(gen)
                        except StopIteration:
                            timers._exit(time.perf_counter() - t0)
                            return
                        timers._exit(time.perf_counter() - t0)
                    yield item
        else:
            @functools.wraps(orig)
            def wrapper(*args, **kwargs):
                if not timers.active or (top_level_only and timers.stack):
                    return orig(*args, **kwargs)
                timers._enter(name)
                t0 = time.perf_counter()
                try:
                    return orig(*args, **kwargs)
                finally:
                    timers._exit(time.perf_counter() - t0)

        setattr(owner, attr, wrapper)
        self._patches.append((owner, attr, raw))

    def unpatch(self) -> None:
        for owner, attr, raw in reversed(self._patches):
            if raw is None:
                delattr(owner, attr)
            else:
                setattr(owner, attr, raw)
        self._patches.clear()


def install(timers: Timers) -> None:
    from omegaconf import DictConfig
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.data import TensorDictReplayBuffer
    from torchrl.envs import EnvBase
    from torchrl.modules import MLP
    from torchrl.objectives import SoftUpdate

    import mmddpg_rl.objectives as objectives
    from mmddpg_rl.algorithms import Parts
    from mmddpg_rl.envs import MujocoBatchEnv, TwoPlayerForce
    from mmddpg_rl.exploration import PlayerOUNoise
    from mmddpg_rl.models import ScaledTanh
    from mmddpg_rl.objectives.common import CostLoss
    from mmddpg_rl.tracking import RunTracker

    p = timers.patch
    p(Collector, "iterator", "collector")
    p(Collector, "rollout", "rollout")
    p(TensorDictSequential, "forward", "policy")
    p(PlayerOUNoise, "forward", "OU noise")
    p(EnvBase, "step_and_maybe_reset", "env.step_and_maybe_reset")
    p(MujocoBatchEnv, "_step", "MujocoBatchEnv._step")
    p(MujocoBatchEnv, "_reset", "MujocoBatchEnv._reset")
    p(TwoPlayerForce, "_inv_call", "TwoPlayerForce")
    p(TwoPlayerForce, "_step", "TwoPlayerForce")
    p(TensorDictReplayBuffer, "extend", "replay extend")
    p(TensorDictReplayBuffer, "sample", "replay sample")
    for cls in {obj for obj in vars(objectives).values() if isinstance(obj, type)}:
        if issubclass(cls, CostLoss):
            for attr, name in LOSS_ENTRY_POINTS.items():
                if attr in cls.__dict__:
                    p(cls, attr, name)
    p(CostLoss, "network", "network call")
    p(CostLoss, "td_target", "td_target")
    p(TensorDictModule, "forward", "TensorDictModule")
    p(MLP, "forward", "MLP")
    p(ScaledTanh, "forward", "ScaledTanh")
    p(torch.optim.Optimizer, "zero_grad", "zero_grad")
    p(torch.Tensor, "backward", "backward")
    p(torch.optim.Adam, "step", "Adam.step")
    p(SoftUpdate, "step", "SoftUpdate.step")
    for obj in vars(objectives).values():  # the project's own target updaters, if any
        if isinstance(obj, type) and issubclass(obj, SoftUpdate) and "step" in obj.__dict__:
            p(obj, "step", "SoftUpdate.step")
    p(RunTracker, "log_metrics", "log_metrics")
    p(RunTracker, "flush", "mlflow flush")
    p(torch.Tensor, "item", ".item()", top_level_only=True)
    p(TensorDictBase, "select", "loop: select", top_level_only=True)
    p(TensorDictBase, "detach", "loop: detach", top_level_only=True)
    p(TensorDictBase, "get", "loop: get", top_level_only=True)
    p(TensorDictBase, "keys", "loop: keys", top_level_only=True)
    p(DictConfig, "__getattr__", "loop: cfg.<key> (OmegaConf)", top_level_only=True)
    p(DictConfig, "get", "loop: cfg.<key> (OmegaConf)", top_level_only=True)
    p(Parts, "active_losses", "loop: active_losses", top_level_only=True)
    p(torch, "stack", "logging: torch.stack(logs)", top_level_only=True)


class Window:
    """The trainer's explicit loop hook: counts env steps and switches ``on``/``off``
    callbacks for ``steps`` steps from ``start``; with ``timers``, times each gradient step
    as the region ``trainer.update``."""

    def __init__(self, start: int, steps: int, on, off, timers: Timers | None = None):
        self.start, self.stop = start, start + steps
        self.on, self.off = on, off
        self.t_on = self.t_off = None
        self.timers = timers

    def hook(self):
        from mmddpg_rl.trainer import LoopHook

        window = self

        class Hook(LoopHook):
            def step(self, step: int) -> None:
                if step == window.start:
                    window.t_on = time.perf_counter()
                    window.on()
                elif step == window.stop:
                    window.off()
                    window.t_off = time.perf_counter()

            def update(self, run):
                timers = window.timers
                if timers is None or not timers.active:
                    return run()
                timers._enter(UPDATE)
                t0 = time.perf_counter()
                try:
                    return run()
                finally:
                    timers._exit(time.perf_counter() - t0)

        return Hook()

    @property
    def seconds(self) -> float:
        if self.t_on is None or self.t_off is None:
            raise RuntimeError("the profiling window never closed: did the trainer change?")
        return self.t_off - self.t_on


def _train(env, algo, *, threads, learning_starts, warmup, steps, log_every, window: Window):
    import tempfile

    from mmddpg_rl.trainer import train

    total = learning_starts + warmup + steps + 10
    with tempfile.TemporaryDirectory(prefix="profile_") as tmp:
        stores = Stores(Path(tmp))
        uri, directory = stores.new()
        overrides = ours_overrides(env, algo, uri, directory, learning_starts=learning_starts,
                                   window=log_every, repeats=1, threads=threads)
        overrides = [o for o in overrides if not o.startswith("total_steps=")]
        train(compose(overrides + [f"total_steps={total}"]), hook=window.hook())


# the loss methods the trainer calls (older trainers: forward; now the two phases)
LOSS_ENTRY_POINTS = {"forward": "loss forward", "critic_losses": "loss: critic phase",
                     "actor_losses": "loss: actor phase"}
_LOSS = set(LOSS_ENTRY_POINTS.values())
UPDATE = "trainer.update"


def _in_loss(p) -> bool:
    return p[0] in _LOSS


GROUPS = [  # (group, predicate on the call path)
    ("env: MujocoBatchEnv._step/_reset (MuJoCo + gymnasium, TensorDict assembly)",
     lambda p: p[-1].startswith("MujocoBatchEnv")),
    ("env: TwoPlayerForce (force write, cost keys)", lambda p: p[-1] == "TwoPlayerForce"),
    ("env: TorchRL step_and_maybe_reset (specs, InitTracker, step_mdp)",
     lambda p: p[-1] == "env.step_and_maybe_reset"),
    ("collector: policy networks (MLP + ScaledTanh)",
     lambda p: "policy" in p and p[-1] in ("MLP", "ScaledTanh")),
    ("collector: OU noise", lambda p: p[-1] == "OU noise"),
    ("collector: policy TensorDict modules", lambda p: "policy" in p),
    ("collector: rollout + iterator bookkeeping",
     lambda p: p[0] in ("collector", "rollout")),
    ("replay: extend", lambda p: p[0] == "replay extend"),
    ("replay: sample", lambda p: p[0] == "replay sample"),
    ("loss: network compute (MLP + ScaledTanh)",
     lambda p: _in_loss(p) and p[-1] in ("MLP", "ScaledTanh")),
    # since functional_forward the network call *is* the compute (F.linear on the parameter
    # tensors); with modules that it does not know it is still to_module + TensorDictModule
    ("loss: network calls (layers' compute, or to_module + TensorDictModule)",
     lambda p: _in_loss(p) and p[-1] in ("network call", "TensorDictModule")),
    ("loss: TD target (value estimator)", lambda p: _in_loss(p) and "td_target" in p),
    ("loss: body (TensorDict select/copy/set, losses, diagnostics)", _in_loss),
    ("backward", lambda p: p[0] == "backward"),
    ("optimizer: zero_grad + fused Adam.step", lambda p: p[0] in ("zero_grad", "Adam.step")),
    ("SoftUpdate.step", lambda p: p[0] == "SoftUpdate.step"),
    ("logging: .item() in the loop", lambda p: p[0] == ".item()"),
    ("logging: MLflow log_metrics + flush", lambda p: p[0] in ("log_metrics", "mlflow flush")),
    ("logging: torch.stack(logs) + means", lambda p: p[0].startswith("logging: torch.stack")),
    ("loop: OmegaConf cfg.<key> reads", lambda p: p[0].startswith("loop: cfg")),
    ("loop: TensorDict get/keys/select/detach", lambda p: p[0] in (
        "loop: get", "loop: keys", "loop: select", "loop: detach")),
    ("loop: parts.active_losses", lambda p: p[0] == "loop: active_losses"),
]


def group(excl: dict[tuple, float]) -> dict[str, float]:
    out = defaultdict(float)
    for path, s in excl.items():
        if path == (UPDATE,):
            out["update: trainer glue (loss sums, output TensorDict)"] += s
            continue
        path = tuple(x for x in path if x != UPDATE)
        for name, pred in GROUPS:
            if pred(path):
                out[name] += s
                break
        else:
            out["other: " + " > ".join(path)] += s
    return out


def _package(filename: str) -> str:
    f = filename.replace("\\", "/")
    for key in ("tensordict", "torchrl", "mlflow", "sqlalchemy", "gymnasium", "mujoco",
                "mmddpg_rl", "omegaconf"):
        if f"/{key}/" in f:
            return key
    if "/torch/" in f:
        return "torch (Python side)"
    if f.startswith("~") or f.startswith("<"):
        return "builtins / C (incl. ATen kernels)"
    return "other Python"


def profile_one(env, algo, *, threads, learning_starts, warmup=100, steps=400) -> dict:
    torch.set_num_threads(threads)
    log_every = max(steps // 2, 1)
    start = learning_starts + warmup
    kw = dict(threads=threads, learning_starts=learning_starts, warmup=warmup, steps=steps,
              log_every=log_every)

    # 1. timers
    timers = Timers()
    install(timers)
    win = Window(start, steps, lambda: setattr(timers, "active", True),
                 lambda: setattr(timers, "active", False), timers)
    try:
        _train(env, algo, window=win, **kw)
    finally:
        timers.unpatch()
    total_us = win.seconds / steps * 1e6
    excl_us = {p: s / steps * 1e6 for p, s in timers.excl.items()}
    calls = {p: n / steps for p, n in timers.calls.items()}
    grouped = group(excl_us)
    grouped["loop glue (unattributed)"] = total_us - sum(excl_us.values())

    # 2. cProfile
    prof = cProfile.Profile()
    win2 = Window(start, steps, prof.enable, prof.disable)
    _train(env, algo, window=win2, **kw)
    st = pstats.Stats(prof)
    by_pkg = defaultdict(float)
    for (filename, _, _), (_, _, tottime, _, _) in st.stats.items():
        by_pkg[_package(filename)] += tottime
    by_pkg = {k: v / steps * 1e6 for k, v in by_pkg.items()}
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(15)
    site = str(Path(torch.__file__).resolve().parent.parent) + "/"
    top = buf.getvalue().replace(site, "").replace(str(ROOT) + "/", "")

    # 3. ATen ops per step (torch.profiler), ours vs the plain reference
    from torch.profiler import ProfilerActivity, profile

    prof3 = {"p": None}

    def on():
        prof3["p"] = profile(activities=[ProfilerActivity.CPU])
        prof3["p"].__enter__()

    def off():
        prof3["p"].__exit__(None, None, None)

    n3 = min(steps, 100)
    _train(env, algo, window=Window(start, n3, on, off), **{**kw, "steps": n3})
    ours_ops = _count_top_aten(prof3["p"]) / n3
    plain_ops = _plain_aten_ops(algo, env, n3)

    return dict(env=env, algo=algo, total_us=total_us, excl=excl_us, calls=calls,
                grouped=grouped,
                cprofile_us=win2.seconds / steps * 1e6,
                by_pkg=by_pkg, top=top, ours_ops=ours_ops, plain_ops=plain_ops,
                log_every=log_every, steps=steps)


def _count_top_aten(prof) -> int:
    """ATen ops not called from inside another ATen op."""
    return sum(1 for e in prof.events() if e.name.startswith("aten::") and
               (e.cpu_parent is None or not e.cpu_parent.name.startswith("aten::")))


def _plain_aten_ops(algo, env, n) -> float:
    from torch.profiler import ProfilerActivity, profile

    s = _plain.make_setup(algo, env)
    replay = _plain.Replay(s, 10_000, 128)
    acting = _plain.Acting(s)
    for _ in range(20):
        acting.step(acting.act())
        _plain.update(s, replay.sample())
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(n):
            acting.step(acting.act())
            _plain.update(s, replay.sample())
    acting.close()
    return _count_top_aten(prof) / n


def report(results: list[dict], threads: int) -> str:
    lines = []
    for r in results:
        total = r["total_us"]
        lines.append(f"### {r['env']} / {r['algo']}: {total:.0f} µs per steady-state step "
                     f"({1e6 / total:.0f} steps/s with the timers on; {r['steps']} steps, "
                     f"MLflow log every {r['log_every']} steps, torch threads {threads})")
        lines.append("")
        lines.append("| where | µs / step | share |")
        lines.append("|---|---:|---:|")
        for name, us in sorted(r["grouped"].items(), key=lambda kv: -kv[1]):
            lines.append(f"| {name} | {us:.0f} | {100 * us / total:.1f}% |")
        lines.append("")
        lines.append(f"ATen ops dispatched per step (top level, torch.profiler): ours "
                     f"{r['ours_ops']:.0f}, plain {r['plain_ops']:.0f}.")
        lines.append("")
        lines.append(f"cProfile, self time per package (µs / step; cProfile's own overhead "
                     f"makes the step {r['cprofile_us']:.0f} µs):")
        lines.append("")
        lines.append("| package | µs / step |")
        lines.append("|---|---:|")
        for k, v in sorted(r["by_pkg"].items(), key=lambda kv: -kv[1]):
            lines.append(f"| {k} | {v:.0f} |")
        lines.append("")
        lines.append("<details><summary>cProfile top 15 by self time</summary>")
        lines.append("")
        lines.append("```")
        lines.append("\n".join(x for x in r["top"].splitlines() if x.strip()))
        lines.append("```")
        lines.append("</details>")
        lines.append("")
        lines.append("<details><summary>every timed region (exclusive µs / step, calls / step)"
                     "</summary>")
        lines.append("")
        lines.append("| call path | µs / step | calls / step |")
        lines.append("|---|---:|---:|")
        for path, us in sorted(r["excl"].items(), key=lambda kv: -kv[1]):
            lines.append(f"| {' > '.join(path)} | {us:.1f} | {r['calls'][path]:.1f} |")
        lines.append("</details>")
        lines.append("")
    return "\n".join(lines)


def main(envs, algos, *, threads: int, steps: int, learning_starts: int) -> str:
    import logging
    import os

    print(f"profiling {envs} x {algos}: {steps} steps after {learning_starts} + 100 "
          f"(load {os.getloadavg()[0]:.2f})", flush=True)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    results = []
    for env in envs:
        for algo in algos:
            t = time.perf_counter()
            results.append(profile_one(env, algo, threads=threads,
                                       learning_starts=learning_starts, steps=steps))
            print(f"  {env}/{algo} done ({time.perf_counter() - t:.0f} s)", flush=True)
    text = report(results, threads)
    print(text)
    return text
