"""Checkpoints that restore a run exactly, and load without executing code.

A checkpoint is a directory:

- ``state.pt`` — tensors only (every network and target, optimiser state, torch RNG), read
  back with ``torch.load(..., weights_only=True)``;
- ``meta.json`` — counters, the MLflow run id, the env's reset RNG state, the resolved config;
- ``buffer/`` — the replay buffer: its filled rows in TensorDict's memmap format
  (``rows/``) and its writer position (``writer.json``) — not its whole preallocated
  capacity, which TorchRL's own ``dumps`` would write (1e6 rows, ~230 MB for Pusher from
  the first checkpoint on). Omitted from the copies logged to MLflow, which are for
  evaluation and inspection.

Directories are written under a temporary name and renamed, so a crash mid-write leaves the
previous checkpoint intact.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from .errors import ConfigError

STATE = "state.pt"
META = "meta.json"
BUFFER = "buffer"


def save_checkpoint(root: Path, step: int, state: dict[str, Any], meta: dict[str, Any],
                    buffer=None, keep: int = 2) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{step:09d}"
    tmp = root / f".tmp_step_{step:09d}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    torch.save(state, tmp / STATE)
    (tmp / META).write_text(json.dumps(meta, indent=1, sort_keys=True))
    if buffer is not None:
        buffer.dump(tmp / BUFFER)
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    for old in sorted(root.glob("step_*"))[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


@dataclass
class BufferSnapshot:
    """What a checkpoint keeps of a replay buffer: the filled rows in storage order, and
    the writer's position (cursor, write count), so a ring buffer resumes exactly."""

    rows: TensorDictBase | None
    writer: dict[str, int]

    @classmethod
    def of(cls, buffer, column: int | None = None) -> "BufferSnapshot":
        """Of ``buffer``; with ``column``, of one seed's column of a seed-batch buffer."""
        n = len(buffer)
        rows = buffer.storage[:n] if n else None
        if rows is not None and column is not None:
            rows = rows[:, column]
        return cls(rows, {k: int(v) for k, v in buffer._writer.state_dict().items()})

    @classmethod
    def side_by_side(cls, snapshots: list["BufferSnapshot"]) -> "BufferSnapshot":
        """Seeds' single-run snapshots as one seed-batch snapshot (the inverse of
        ``of(buffer, column=k)``); seeds of one batch share the writer position."""
        first = snapshots[0]
        rows = None if first.rows is None else torch.stack([s.rows for s in snapshots], dim=1)
        return cls(rows, first.writer)

    def dump(self, path: Path) -> None:
        path.mkdir(parents=True)
        if self.rows is not None:
            # a GPU run's rows, copied to host memory and waited for, then written
            self.rows.to("cpu", non_blocking=False).memmap(path / "rows")
        (path / "writer.json").write_text(json.dumps(self.writer))

    @classmethod
    def load(cls, path: Path) -> "BufferSnapshot":
        """Read back what :meth:`dump` wrote (memmap and JSON: no code runs)."""
        path = Path(path)
        rows = TensorDict.load_memmap(path / "rows") if (path / "rows").exists() else None
        return cls(rows, json.loads((path / "writer.json").read_text()))

    def restore(self, buffer) -> None:
        """Refill an empty ``buffer``: the same rows in the same slots, the same cursor."""
        if self.rows is not None:
            buffer.extend(self.rows)
        buffer._writer.load_state_dict(self.writer)


def load_buffer(buffer, path: Path) -> None:
    """Refill an empty ``buffer`` from a checkpoint's ``buffer/``."""
    path = Path(path)
    if not (path / "writer.json").exists():  # a checkpoint from before BufferSnapshot
        buffer.loads(path)
        return
    BufferSnapshot.load(path).restore(buffer)


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint directory, or a run's checkpoint root (its latest checkpoint)."""
    path = Path(path)
    if (path / META).exists():
        return path
    found = sorted(path.glob("step_*/" + META))
    if not found:
        raise ConfigError(f"resume={str(path)!r} holds no checkpoint (no {META} found)")
    return found[-1].parent


def load_checkpoint(path: str | Path) -> tuple[dict[str, Any], dict[str, Any], Path]:
    path = resolve_checkpoint(path)
    state = torch.load(path / STATE, map_location="cpu", weights_only=True)
    meta = json.loads((path / META).read_text())
    return state, meta, path


def load_user_policy(path: str | Path):
    """The trained user actor of a checkpoint (deterministic, no exploration) and its config.

    Networks are rebuilt from the stored config and filled from tensors only.
    """
    from omegaconf import OmegaConf

    from .algorithms import get_algorithm
    from .envs import make_env

    state, meta, _ = load_checkpoint(path)
    cfg = OmegaConf.create(meta["config"])
    algo = get_algorithm(cfg.algo.name)
    env = make_env(cfg.env.name, adversary_force=algo.uses_force, init_tracker=False,
                   body=cfg.env.get("body"), arm_joints=cfg.env.get("arm_joints"))
    parts = algo.build(cfg, env)
    parts.loss.load_state_dict(state["loss"])
    env.close()
    parts.user_actor.eval()
    return parts.user_actor, meta
