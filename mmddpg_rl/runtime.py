"""Where a run computes: its torch threads, its torch device and its float32 matmul precision.

``torch_threads``: ``auto`` (the default) gives a run its share of the cores it may run on
(``os.sched_getaffinity``): all of them for a lone run, ``cores // jobs`` (at least 1) for
each of ``jobs`` runs at once (a study's or an ablation's ``jobs``, a Hydra multirun's
joblib ``n_jobs``); an integer is taken as it is (``1``: the old default, 0: torch's own).
``OMP_NUM_THREADS``, when set, caps ``auto`` (the usual way to hold every OpenMP library of a
shared machine, or of a test suite that runs jobs side by side, to a thread count): torch's
threads stall badly on cores other processes keep busy (docs/speed.md).

``device``: the networks, the exploration noise, the replay buffer and every update live on
it; MuJoCo always steps on the CPU, and the TorchRL env (whose device this is) moves each
step's TensorDict across. ``matmul_precision`` is PyTorch's
``torch.set_float32_matmul_precision``, held for each update (not for acting, whose one-row
matmuls only lose by it): ``highest`` (the default) keeps float32 matmuls; ``medium`` lets
them run in bfloat16 with float32 accumulation where the hardware has it (on CPUs with AMX
or AVX512-BF16, about a quarter off a batch of seeds' update here), and ``high`` allows TF32
on CUDA GPUs. Anything but ``highest`` changes the numbers a run produces, so it is a
setting of the run, logged with it, never changed on resume.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

import torch

from .errors import bad_value
from hydra.types import RunMode

MATMUL_PRECISIONS = ("highest", "high", "medium")


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity: a cgroup's or taskset's share)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no sched_getaffinity (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def omp_cap() -> int | None:
    """``OMP_NUM_THREADS`` as a positive integer, or None when unset or not one."""
    raw = os.environ.get("OMP_NUM_THREADS", "").strip()
    return int(raw) if raw.isdigit() and int(raw) > 0 else None


def check_torch_threads(value, key: str = "torch_threads", minimum: int = 0) -> None:
    """``auto`` or an integer >= ``minimum``; else ``ConfigError`` naming the value."""
    if value == "auto":
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        zero = " (0: torch's default)" if minimum == 0 else ""
        raise bad_value(key, value, f"auto (this run's share of the cores), or an integer "
                        f">= {minimum}{zero}")


def resolve_torch_threads(value, jobs: int = 1, cores: int | None = None, *,
                          key: str = "torch_threads", minimum: int = 0) -> int:
    """The thread count ``value`` means for one of ``jobs`` runs at once on ``cores`` cores
    (default: :func:`available_cores`): ``auto`` -> ``max(1, cores // jobs)``, at most
    ``OMP_NUM_THREADS`` when that is set; an integer -> itself (0: leave torch's default)."""
    check_torch_threads(value, key, minimum)
    if value != "auto":
        return value
    cores = available_cores() if cores is None else cores
    share = max(1, cores // max(1, jobs))
    cap = omp_cap()
    return share if cap is None else min(share, cap)


def apply_torch_threads(value, jobs: int = 1, cores: int | None = None) -> int:
    """Set torch's intra-op threads to what ``value`` means here; returns the count set."""
    threads = resolve_torch_threads(value, jobs, cores)
    if threads:
        torch.set_num_threads(threads)
    return torch.get_num_threads()


def apply_torch_threads_noted(value, jobs: int = 1, cores: int | None = None) -> int:
    """:func:`apply_torch_threads`, with :func:`contention_note`'s line on stderr when
    ``auto`` chose several threads on cores that other processes keep busy."""
    threads = apply_torch_threads(value, jobs, cores)
    note = contention_note(threads, cores) if value == "auto" else None
    if note:
        print(note, file=sys.stderr, flush=True)
    return threads


def contention_note(threads: int, cores: int | None = None, load: float | None = None
                    ) -> str | None:
    """A one-line note when ``threads`` > 1 intra-op threads start on cores that other
    processes already keep busy (the 1-minute load average, ``load``, above the cores the
    run leaves free): torch's threads then wait on each other at every parallel op, and a
    step can take ten times as long (docs/speed.md). None when there is nothing to say."""
    if threads <= 1:
        return None
    cores = available_cores() if cores is None else cores
    try:
        load = os.getloadavg()[0] if load is None else load
    except (AttributeError, OSError):
        return None
    if load <= cores - threads + 0.5:
        return None
    return (f"note: torch_threads resolved to {threads} on {cores} cores with a load average "
            f"of {load:.1f}: intra-op threads stall on busy cores; torch_threads=1 avoids it")


def sweep_share(hydra_cfg) -> tuple[int, int]:
    """``(cores, jobs)`` of a job Hydra launched (``HydraConfig.get()``): how many cores it
    may use and how many jobs use them at once. A lone run, the basic launcher (one job
    after another) and launchers that give each job its own CPUs (Slurm's
    ``cpus_per_task``, Ray's ``num_cpus``) are one job; the joblib launcher runs ``n_jobs``
    at once (negative: ``cores + 1 + n_jobs``, as joblib counts)."""

    cores = available_cores()
    if hydra_cfg is None or hydra_cfg.get("mode") != RunMode.MULTIRUN:
        return cores, 1
    launcher = hydra_cfg.get("launcher") or {}
    target = str(launcher.get("_target_", "")).lower()
    if "joblib" in target:
        n = launcher.get("n_jobs")
        n = -1 if n is None else int(n)
        return cores, max(1, cores + 1 + n if n < 0 else n)
    own = launcher.get("cpus_per_task") or (launcher.get("ray") or {}).get(
        "remote", {}).get("num_cpus")
    if isinstance(own, int) and own > 0:
        return min(cores, own), 1
    return cores, 1


def resolve_device(name: str) -> torch.device:
    """``cpu``, ``cuda`` or ``cuda:N``; a CUDA device must exist on this machine."""
    allowed = "cpu, cuda or cuda:N (N a GPU index)"
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise bad_value("device", name, allowed) from None
    if device.type not in ("cpu", "cuda") or (device.type == "cpu" and device.index):
        raise bad_value("device", name, allowed)
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise bad_value("device", name, "cpu: this machine has no CUDA GPU "
                            "(torch.cuda.is_available() is False)")
        if device.index is not None and device.index >= count:
            raise bad_value("device", name, f"cpu or cuda:0 .. cuda:{count - 1}")
        if device.index is None:
            device = torch.device("cuda", torch.cuda.current_device())
    return device


def use_device(device: torch.device) -> torch.device:
    """Make a CUDA ``device`` the process's current one (a no-op on the CPU).

    Host copies (``.cpu()`` of the replay rows at a checkpoint) wait on the *current*
    device's stream; with ``cuda:N`` not current they would not wait for the copies.
    """
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return device


def check_matmul_precision(value: str) -> None:
    if value not in MATMUL_PRECISIONS:
        raise bad_value("matmul_precision", value, f"one of {', '.join(MATMUL_PRECISIONS)}")


@contextmanager
def matmul_precision(value: str):
    """``torch.set_float32_matmul_precision(value)`` for the duration, then as it was."""
    before = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(value)
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(before)


def rng_state(device: torch.device) -> dict[str, torch.Tensor]:
    """Every torch RNG a run draws from: the CPU's, and its GPU's when it has one."""
    state = {"torch_rng": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda_rng"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict, device: torch.device) -> None:
    torch.set_rng_state(state["torch_rng"])
    if device.type == "cuda" and "cuda_rng" in state:
        torch.cuda.set_rng_state(state["cuda_rng"], device)
