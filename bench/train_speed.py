"""Training speed, side by side: our trainer, SB3 DDPG, the plain-PyTorch reference and the FLOP ceiling.

    python bench/train_speed.py                      # 5 algos x 2 envs, ~5-10 min on 2 cores
    python bench/train_speed.py --quick              # ~2 min: reacher, shorter windows
    python bench/train_speed.py --envs reacher --algos ddpg mmddpg --window 1000 --repeats 5
    python bench/train_speed.py --markdown docs/speed_table.md
    python bench/train_speed.py --profile            # where our step's time goes (ddpg, mmddpg)
    python bench/train_speed.py --threads auto 1     # ours at the default and at 1 thread

All at batch 128, [256, 256] networks, one update per env step. The header names the CPU
(model, the SIMD flags that decide matmul speed: AVX2, AVX-512, AMX) and the cores this
process may use. Threads: ours at ``--threads`` (default ``auto``, the project's default:
every core of this process's affinity; an integer: that many; several: each measured), the
plain reference at ours' count, SB3 twice: at its defaults (torch's default thread count, which SB3
leaves alone) and at 1 thread.

- **ours**: ``mmddpg_rl.trainer.train`` on a composed config (a fresh SQLite store in a temp
  dir, ``learning_starts=L``, ``total_steps`` = L + repeats·window rounded up to a window,
  ``log_every=window``); the ``train/steps_per_second`` history read back from MLflow, every
  window that starts before L dropped; min / median / max over the rest. This is end-to-end
  training throughput: env, collector, policy, replay, loss, backward, Adam, soft update,
  logging.
- **SB3 DDPG**: stable-baselines3's DDPG on plain ``gymnasium.make("Reacher-v5" | "Pusher-v5")``
  at the same settings (buffer 1e6, learning_starts L, train_freq 1, gradient_steps 1, OU
  σ=0.2 θ=0.15 dt=0.01 in units of the bound, γ=0.99, τ=0.005, critic lr 1e-3 / actor lr
  1e-4), timed over the same windows after learning_starts with a callback, at torch's
  default threads and at 1 thread. SB3 has only DDPG; every algorithm's ratio is against
  it. (SB3 uses one activation for both networks,
  ReLU, where our actors use tanh; and plain, not fused, Adam: its default.)
- **plain**: ``bench/_plain.py``, the same update written in plain PyTorch (no TorchRL, no
  TensorDict) plus one raw Gymnasium env step, one replay sample and one acting forward per
  update: plain steps/s = 1 / (env + sample + act + update); "update ms" is the update alone.
- **FLOP ceiling**: the update's FLOPs (``FlopCounterMode``) and the measured time of
  exactly the update's matmuls (every mm/addmm it runs, replayed with its shapes and strides):
  updates/s if only the FLOPs cost time. "% of ceiling" = ours steps/s / ceiling.

"overhead over plain" = how much longer our step takes than the plain one's (plain/ours − 1).
Measurements interleave (SB3, then per algorithm ours and plain) so that a change in machine
load hits all columns alike; the header prints the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _plain  # noqa: E402
from _timing import Stores, compose, ours_overrides, plan  # noqa: E402,F401

from mmddpg_rl.config import AlgoConfig  # noqa: E402  (the shared defaults, paper Table II)

ROOT = Path(__file__).resolve().parent.parent
#: torch's own thread count in this process, before anything sets one: SB3 at its defaults
TORCH_DEFAULT_THREADS = torch.get_num_threads()
ALGOS = _plain.ALGOS
ENVS = ("reacher", "pusher")
GYM_IDS = {"reacher": "Reacher-v5", "pusher": "Pusher-v5"}


# --------------------------------------------------------------------------- machine
#: the CPU flags that decide how fast small float32 / bfloat16 matmuls run
SIMD_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile", "amx_bf16")


def cpu_model_and_flags() -> tuple[str, list[str]]:
    """``/proc/cpuinfo``'s model name and which of :data:`SIMD_FLAGS` it lists."""
    model, flags = "unknown", []
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and model == "unknown":
                model = value.strip()
            elif key.strip() == "flags" and not flags:
                have = set(value.split())
                flags = [f for f in SIMD_FLAGS if f in have]
    except OSError:
        pass
    return model, flags


def cpu_line(info: dict) -> str:
    flags = info["flags"]
    missing = [name for name, flag in (("AVX-512", "avx512f"), ("AMX", "amx_tile"))
               if flag not in flags]
    return (f"{info['cpu']} ({' '.join(flags) or 'no AVX2'}"
            f"{'; no ' + ', no '.join(missing) if missing else ''}; torch sees "
            f"{info['capability']}), {info['cores']} cores in this process's affinity of "
            f"{info['nproc']}, torch's default {info['torch_default_threads']} threads")


def machine_info(threads) -> dict:
    from mmddpg_rl.runtime import available_cores

    model, flags = cpu_model_and_flags()
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "mmddpg_rl/trainer.py",
             "mmddpg_rl/objectives", "mmddpg_rl/algorithms", "mmddpg_rl/models.py",
             "mmddpg_rl/exploration.py", "mmddpg_rl/envs"],
            cwd=ROOT, capture_output=True, text=True).stdout.split()
        dirty = [d for d in dirty if "/" in d or d.endswith(".py")]
    except OSError:
        commit, dirty = "?", []
    import stable_baselines3
    import torchrl

    return {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "nproc": os.cpu_count(),
        "cores": available_cores(),
        "cpu": model,
        "flags": flags,
        "torch_default_threads": TORCH_DEFAULT_THREADS,
        "capability": torch.backends.cpu.get_cpu_capability(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "sb3": stable_baselines3.__version__,
        "threads": threads,
        "commit": commit + (f" (uncommitted changes in {', '.join(dirty)})" if dirty else ""),
    }


def load() -> str:
    return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


# --------------------------------------------------------------------------- ours
def run_ours(env, algo, stores: Stores, *, learning_starts, window, repeats, threads,
             extra=()):
    """steps/s of every steady-state window (those that start at or after L)."""
    from mlflow.tracking import MlflowClient

    from mmddpg_rl.trainer import train

    uri, directory = stores.new()
    cfg = compose(ours_overrides(env, algo, uri, directory, learning_starts=learning_starts,
                                 window=window, repeats=repeats, threads=threads, extra=extra))
    run_id = train(cfg)
    hist = MlflowClient(tracking_uri=uri).get_metric_history(run_id, "train/steps_per_second")
    rates = [m.value for m in sorted(hist, key=lambda m: m.step)
             if m.step - window >= learning_starts]
    shutil.rmtree(directory, ignore_errors=True)
    if not rates:
        raise RuntimeError(f"{env}/{algo}: no steady-state window was logged")
    return rates


# --------------------------------------------------------------------------- SB3
def run_sb3(env, *, learning_starts, window, repeats, threads, seed=0):
    """SB3 DDPG steps/s over ``repeats`` windows of ``window`` steps after learning_starts."""
    import gymnasium as gym
    from stable_baselines3 import DDPG
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise
    from stable_baselines3.common.utils import update_learning_rate

    torch.set_num_threads(threads)

    class TableIIDDPG(DDPG):
        """Critic lr 1e-3, actor lr 1e-4 (SB3 otherwise gives both one learning rate)."""

        def _update_learning_rate(self, optimizers):
            update_learning_rate(self.critic.optimizer, AlgoConfig.critic_lr)
            update_learning_rate(self.actor.optimizer, AlgoConfig.user_lr)

    class Windows(BaseCallback):
        # on_step runs after env step n; the update of step n follows it. A window from
        # the callback of step L+1+kW to that of L+1+(k+1)W holds W env steps and W updates.
        def __init__(self):
            super().__init__()
            self.marks = []

        def _on_step(self) -> bool:
            n = self.num_timesteps - (learning_starts + 1)
            if n >= 0 and n % window == 0:
                self.marks.append(time.perf_counter())
            return True

    genv = gym.make(GYM_IDS[env])
    dim = genv.action_space.shape[0]
    # SB3 adds the noise in the [-1, 1]-scaled action space: σ is in units of the bound.
    noise = OrnsteinUhlenbeckActionNoise(mean=np.zeros(dim), sigma=0.2 * np.ones(dim),
                                         theta=0.15, dt=0.01)
    model = TableIIDDPG(
        "MlpPolicy", genv, learning_rate=AlgoConfig.critic_lr, buffer_size=1_000_000,
        learning_starts=learning_starts, batch_size=128, tau=AlgoConfig.tau, gamma=AlgoConfig.gamma,
        train_freq=1, gradient_steps=1, action_noise=noise,
        policy_kwargs=dict(net_arch=dict(pi=[256, 256], qf=[256, 256])),
        verbose=0, seed=seed, device="cpu",
    )
    cb = Windows()
    model.learn(total_timesteps=learning_starts + 1 + repeats * window, callback=cb)
    genv.close()
    marks = np.asarray(cb.marks)
    return (window / np.diff(marks)).tolist()


# --------------------------------------------------------------------------- table
def stats(x) -> tuple[float, float, float]:
    return float(np.min(x)), float(np.median(x)), float(np.max(x))


def fmt_range(x) -> str:
    lo, med, hi = stats(x)
    return f"{lo:.0f} / **{med:.0f}** / {hi:.0f}"


HEADER = ["algo (ours' threads)", "ours steps/s (min / med / max)",
          "SB3 DDPG, its defaults (T threads)", "SB3 DDPG, 1 thread", "ours / SB3 defaults",
          "ours / SB3 1 thread", "plain steps/s", "overhead over plain", "update ms (plain)",
          "GFLOP / update", "FLOP ceiling updates/s", "% of FLOP ceiling"]


def _ratio(ours: float, sb3) -> str:
    return f"{ours / np.median(sb3):.2f}x" if sb3 else "-"


def table_rows(env, results) -> list[list[str]]:
    rows = []
    sb3, sb3_one = results.get((env, "sb3")), results.get((env, "sb3_1"))
    for key, r in results.items():
        if len(key) != 3 or key[0] != env:
            continue
        _, algo, label = key
        ours = float(np.median(r["ours"]))
        plain, ceil = r["plain"], r["ceiling"]
        rows.append([
            f"{algo} ({label})",
            fmt_range(r["ours"]),
            f"{fmt_range(sb3)} ({TORCH_DEFAULT_THREADS})" if sb3 else "-",
            fmt_range(sb3_one) if sb3_one else "-",
            _ratio(ours, sb3),
            _ratio(ours, sb3_one),
            f"{plain.steps_per_s:.0f}",
            f"{(plain.steps_per_s / ours - 1) * 100:+.0f}%",
            f"{plain.update_ms:.2f}",
            f"{ceil.gflop:.3f}",
            f"{ceil.updates_per_s:.0f}",
            f"{100 * ours / ceil.updates_per_s:.0f}%",
        ])
    return rows


def markdown_table(rows) -> str:
    out = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def plain_table(rows) -> str:
    rows = [HEADER] + [[c.replace("**", "") for c in r] for r in rows]
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER))]
    return "\n".join("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in
                               enumerate(zip(r, widths))) for r in rows)


def detail_lines(env, results) -> list[str]:
    lines = []
    for key, r in results.items():
        if len(key) != 3 or key[0] != env:
            continue
        _, algo, label = key
        p, c = r["plain"].phase_us, r["ceiling"]
        lines.append(
            f"{algo} ({label}): plain µs/step env {p['env']:.0f}, sample {p['sample']:.0f}, act "
            f"{p['act']:.0f}, loss fwd {p['loss_forward']:.0f}, backward {p['backward']:.0f}, "
            f"Adam {p['optimizer']:.0f}, lerp {p['lerp']:.0f}; {c.n_matmuls} matmuls at "
            f"{c.rate:.0f} GFLOP/s = {c.matmul_s * 1e3:.2f} ms")
    return lines


def shape_lines(env, results, algo="ddpg") -> list[str]:
    """The measured matmul rate on each of one update's matmul shapes."""
    r = next((results[k] for k in results if len(k) == 3 and k[:2] == (env, algo)), None) or \
        next((results[k] for k in results if len(k) == 3 and k[0] == env), None)
    if r is None:
        return []
    rows = sorted(r["ceiling"].shapes, key=lambda x: -x[2])
    return [f"{op} {'x'.join(str(list(d)) for d in dims)}: {n}/update, {rate:.0f} GFLOP/s"
            for op, dims, n, rate in rows]


# --------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", nargs="+", choices=ENVS, default=list(ENVS))
    ap.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    ap.add_argument("--window", type=int, help="env steps per timed window (500)")
    ap.add_argument("--repeats", type=int, help="timed windows per measurement (3)")
    ap.add_argument("--learning-starts", type=int, help="(500)")
    ap.add_argument("--threads", nargs="+", default=["auto"],
                    help="ours' torch_threads, each measured: auto (the project's default: "
                         "this process's cores) or an integer; the plain reference runs at ours' count")
    ap.add_argument("--quick", action="store_true",
                    help="~1-2 min: reacher only; window 250, 2 repeats, L=250 unless given")
    ap.add_argument("--no-sb3", action="store_true", help="skip the SB3 columns")
    ap.add_argument("--markdown", type=Path, help="also write the tables as markdown here")
    ap.add_argument("--profile", action="store_true",
                    help="instead: where our training step's time goes (bench/_profile.py)")
    ap.add_argument("--profile-steps", type=int, default=400)
    args = ap.parse_args(argv)
    os.environ.setdefault("RL_WARNINGS", "0")
    import logging

    import mlflow  # noqa: F401  (configures its loggers on import; quiet them after)
    import torchrl  # noqa: F401

    for name in ("torchrl", "mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)
    defaults = (250, 2, 250) if args.quick else (500, 3, 500)
    if args.quick and args.envs == list(ENVS):
        args.envs = ["reacher"]
    args.window = args.window or defaults[0]
    args.repeats = args.repeats or defaults[1]
    args.learning_starts = args.learning_starts if args.learning_starts is not None else defaults[2]
    from mmddpg_rl.errors import ConfigError
    from mmddpg_rl.runtime import resolve_torch_threads

    try:  # label -> (the torch_threads value ours runs at, the count it resolves to here)
        values = [int(v) if v.lstrip("-").isdigit() else v for v in args.threads]
        settings = {(f"auto={resolve_torch_threads(v)}" if v == "auto" else str(v)):
                    (v, resolve_torch_threads(v) or TORCH_DEFAULT_THREADS) for v in values}
    except ConfigError as err:
        ap.error(str(err).replace("torch_threads", "--threads"))
    first = next(iter(settings.values()))[1]
    torch.set_num_threads(first)

    if args.profile:
        import _profile

        algos = args.algos if args.algos != list(ALGOS) else ["ddpg", "mmddpg"]
        envs = args.envs if args.envs != list(ENVS) else ["reacher"]
        text = _profile.main(envs, algos, threads=first, steps=args.profile_steps,
                             learning_starts=args.learning_starts)
        if args.markdown:
            args.markdown.write_text(text)
        return 0

    info = machine_info(first)
    head = (f"{info['date']}  CPU: {cpu_line(info)}; torch {info['torch']}, torchrl "
            f"{info['torchrl']}, SB3 {info['sb3']}; ours at torch_threads "
            f"{', '.join(settings)}, SB3 at {TORCH_DEFAULT_THREADS} and 1 thread; commit "
            f"{info['commit']}")
    print(head)
    print(f"window {args.window}, repeats {args.repeats}, learning_starts "
          f"{args.learning_starts}; load average at start {load()}", flush=True)

    # the plain update computes our losses: same weights, same batch -> same values
    diffs = [d for env in args.envs for algo in args.algos
             for d in _plain.check_against_ours(algo, env)]
    check = (f"plain check: both phases' losses equal ours on the same weights and batch "
             f"(largest relative difference {max(diffs):.1e})")
    print(check, flush=True)
    if max(diffs) > 1e-5:
        raise SystemExit("the plain losses differ from ours: bench/_plain.py is out of date")

    results: dict = {}
    caches: dict = {}  # per thread count: the matmul rates
    t_start = time.perf_counter()

    def sb3(env, key, threads, kw):
        t = time.perf_counter()
        results[(env, key)] = run_sb3(env, threads=threads, **kw)
        print(f"  {env:8} sb3 ddpg, {threads} thread(s): {fmt_range(results[(env, key)])} "
              f"steps/s ({time.perf_counter() - t:.0f} s, load {load()})", flush=True)

    with tempfile.TemporaryDirectory(prefix="train_speed_") as tmp:
        stores = Stores(Path(tmp))
        for env in args.envs:
            kw = dict(learning_starts=args.learning_starts, window=args.window,
                      repeats=args.repeats)
            # SB3 at its defaults first and at 1 thread last: they bracket ours in time
            if not args.no_sb3:
                sb3(env, "sb3", TORCH_DEFAULT_THREADS, kw)
            for algo in args.algos:
                for label, (value, count) in settings.items():
                    t = time.perf_counter()
                    ours = run_ours(env, algo, stores, threads=value, **kw)
                    torch.set_num_threads(count)
                    plain = _plain.run_plain(algo, env, window=args.window,
                                             repeats=args.repeats)
                    ceiling = _plain.matmul_ceiling(algo, env, caches.setdefault(count, {}))
                    results[(env, algo, label)] = dict(ours=ours, plain=plain, ceiling=ceiling)
                    print(f"  {env:8} {algo:9} ({label}) ours {fmt_range(ours)}, plain "
                          f"{plain.steps_per_s:.0f} steps/s ({time.perf_counter() - t:.0f} s, "
                          f"load {load()})", flush=True)
            if not args.no_sb3:
                sb3(env, "sb3_1", 1, kw)
    elapsed = time.perf_counter() - t_start
    tail = f"load average at end {load()}; {elapsed / 60:.1f} min"
    print(tail)

    md = [f"{head}  ", f"`{' '.join(['python bench/train_speed.py', *(argv or sys.argv[1:])])}`"
          f" — window {args.window}, repeats {args.repeats}, learning_starts "
          f"{args.learning_starts}; {tail}  ", check, ""]
    for env in args.envs:
        rows = table_rows(env, results)
        print(f"\n{env} (steps/s: min / median / max over windows; SB3 at its defaults = "
              f"torch's {TORCH_DEFAULT_THREADS} threads)")
        print(plain_table(rows))
        for line in detail_lines(env, results):
            print("  " + line)
        shapes = shape_lines(env, results)
        print("  matmul rate by shape (one ddpg update): " + "; ".join(shapes))
        md += [f"**{env}**", "", markdown_table(rows), "",
               *[f"- {line}" for line in detail_lines(env, results)],
               "- matmul rate by shape, one ddpg update: " + "; ".join(shapes), ""]
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text("\n".join(md))
        print(f"\nwrote {args.markdown}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
