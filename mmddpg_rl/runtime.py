"""Where a run computes: its torch device and its float32 matmul precision.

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

from contextlib import contextmanager

import torch

from .errors import bad_value

MATMUL_PRECISIONS = ("highest", "high", "medium")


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
