"""Checkpoints that restore a run exactly, and load without executing code.

A checkpoint is a directory:

- ``state.pt`` — tensors only (every network and target, optimiser state, torch RNG), read
  back with ``torch.load(..., weights_only=True)``;
- ``meta.json`` — counters, the MLflow run id, the env's reset RNG state, the resolved config;
- ``buffer/`` — the replay buffer: its filled rows in TensorDict's memmap format
  (``rows/``) and its writer position (``writer.json``) — not its whole preallocated
  capacity, which TorchRL's own ``dumps`` would write (1e6 rows, ~230 MB for Pusher from
  the first checkpoint on). Omitted from the copies logged to MLflow, which are for
  evaluation and inspection;
- ``manifest.json`` — every file's size and SHA-256, written last (checkpoints from before
  it existed load without it).

Directories are written under a temporary name unique to the writing process
(``.tmp_step_<step>.<pid>``) and renamed, so a crash mid-write leaves the previous checkpoint
intact; a write that fails (disk full) is removed and said in one line naming the path and
the checkpoints kept.

One process owns a run: ``own_run`` takes an exclusive ``flock`` on ``<root>/.lock`` (the
run's checkpoint root) for the life of the process, before the run is opened, so a second
``resume=`` of the same run is refused in one line; under the lock, temporary directories a
dead writer left are swept.

Reading is tensors and JSON only, and never writes: the replay rows are read by this
module's own reader of TensorDict's memmap layout (each leaf a plain tensor whose file size
must match its declared dtype and shape; a non-tensor leaf, a pickle, a link or any file
the layout does not declare is refused), never through ``TensorDict.load_memmap`` (which
unpickles non-tensor fields and maps files writable). A damaged checkpoint given
explicitly is refused in one line naming the file; a run's checkpoint root falls back to
its newest intact checkpoint and says so on stderr.
"""

from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import pickle
import shutil
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from .errors import ConfigError
from .files import sha256, swap_in
from omegaconf import OmegaConf
from .algorithms import get_algorithm
from .envs import make_env

STATE = "state.pt"
META = "meta.json"
BUFFER = "buffer"
MANIFEST = "manifest.json"
WRITER = "writer.json"
#: what a copy logged to MLflow holds, in upload order: the manifest last, so its presence
#: says the copy is complete
ARTIFACT_FILES = (STATE, META, MANIFEST)


class DamagedCheckpoint(ConfigError):
    """A checkpoint file that is truncated, corrupt, or not tensors and JSON."""


LOCK = ".lock"
_OWNED: dict[str, int] = {}  # checkpoint root -> the open, locked lock file (never closed)


class RunInUse(ConfigError):
    """Another process owns the run (holds its checkpoint root's lock)."""


def own_run(root: Path) -> None:
    """Own the run whose checkpoint root is ``root`` for the life of this process: an
    exclusive ``flock`` on ``root/.lock`` (created if need be), released by the kernel when
    the process ends however it ends (SIGKILL included). A second process is refused in one
    line naming the owner's pid. Then the temporary directories no live writer can own any
    more are swept. Idempotent within a process."""
    root = Path(root)
    key = str(root.resolve())
    if key in _OWNED:
        return
    root.mkdir(parents=True, exist_ok=True)
    fd = os.open(root / LOCK, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        raise RunInUse(f"run {root.name} is in use: process {owner} owns its checkpoint root "
                       f"{root} (one process per run; wait for it to end, or stop it, then "
                       "resume)") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    _OWNED[key] = fd
    # no other process writes here: every half-written step is stale, and a step moved aside
    # by a swap that a kill interrupted (files.swap_in) goes back where its replacement is
    # missing, else it is stale too
    for old in root.glob(".step_*.old"):
        final = root / old.name[1:].rsplit(".", 2)[0]
        if final.exists():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.rename(final)
    for tmp in root.glob(".tmp_step_*"):
        shutil.rmtree(tmp, ignore_errors=True)


def save_checkpoint(root: Path, step: int, state: dict[str, Any], meta: dict[str, Any],
                    buffer=None, keep: int = 2) -> Path:
    own_run(root)
    final = root / f"step_{step:09d}"
    tmp = root / f".tmp_step_{step:09d}.{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        torch.save(state, tmp / STATE)
        (tmp / META).write_text(json.dumps(meta, indent=1, sort_keys=True))
        if buffer is not None:
            buffer.dump(tmp / BUFFER)
        write_manifest(tmp)
    except (OSError, RuntimeError) as exc:  # torch.save reports a full disk as RuntimeError
        full = _short_of_space(root)  # before the partial files are removed
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, RuntimeError) and not full:
            raise
        if full:  # torch's own words for it are "unexpected pos 17152 vs 17104"
            why = f"{os.strerror(errno.ENOSPC)} (the disk is full)"
        else:
            why = exc.strerror or str(exc) or type(exc).__name__
        kept = [p.name for p in checkpoint_steps(root)]
        raise ConfigError(f"cannot write checkpoint {final}: {why}; kept: "
                          f"{', '.join(kept) if kept else 'no earlier checkpoint'} in "
                          f"{root}") from None
    swap_in(tmp, final)  # a step written again (a resumed run) replaces its directory whole
    for old in checkpoint_steps(root)[keep:]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _short_of_space(path: Path, margin: int = 1 << 20) -> bool:
    """Less than ``margin`` bytes free where ``path`` lives (a write failed for want of
    room, whatever exception the writer raised)."""
    try:
        return shutil.disk_usage(path).free < margin
    except OSError:
        return False


# --------------------------------------------------------------------------- integrity
def write_manifest(path: Path) -> None:
    """Every file under checkpoint ``path``: its size and SHA-256."""
    files = {str(f.relative_to(path)): {"bytes": f.stat().st_size, "sha256": sha256(f)}
             for f in sorted(path.rglob("*")) if f.is_file()}
    (path / MANIFEST).write_text(json.dumps({"files": files}, indent=1))


def check_manifest(path: Path) -> None:
    """Each file the manifest lists matches its size and hash (the replay buffer may be
    absent altogether: the copies logged to MLflow leave it out)."""
    if not (path / MANIFEST).exists():
        return  # written before manifests existed: the readers' own checks still apply
    files = _read_json(path / MANIFEST).get("files")
    if not isinstance(files, dict):
        raise DamagedCheckpoint(f"{path / MANIFEST} is damaged (no file list)")
    has_buffer = (path / BUFFER).exists()
    for rel, want in files.items():
        f = _inside(path, rel)
        if not has_buffer and Path(rel).parts[0] == BUFFER:
            continue
        if not f.is_file() or f.is_symlink():
            raise DamagedCheckpoint(f"{f} is missing (listed in {path / MANIFEST})")
        if f.stat().st_size != want.get("bytes") or sha256(f) != want.get("sha256"):
            raise DamagedCheckpoint(f"{f} is damaged: its size or SHA-256 differs from "
                                    f"{path / MANIFEST}")


def _inside(root: Path, rel: str) -> Path:
    """``root / rel`` for a plain relative name (no absolute path, no ``..``)."""
    parts = Path(rel).parts
    if not parts or Path(rel).is_absolute() or any(p in ("..", ".", "") for p in parts):
        raise DamagedCheckpoint(f"{root}: refused file name {rel!r} (outside the checkpoint)")
    return root.joinpath(*parts)


def _read_json(path: Path) -> Any:
    if path.is_symlink() or not path.is_file():
        raise DamagedCheckpoint(f"{path} is missing or not a plain file")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise DamagedCheckpoint(f"{path} is damaged: not readable JSON ({exc})") from None


def _load_state(path: Path) -> dict[str, Any]:
    if path.is_symlink() or not path.is_file():
        raise DamagedCheckpoint(f"{path} is missing or not a plain file")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DamagedCheckpoint(f"{path} refused: it holds something other than tensors "
                                f"({first})") from None
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DamagedCheckpoint(f"{path} is damaged: not a readable tensor file "
                                f"({first})") from None


# --------------------------------------------------------------------------- replay rows
_RESERVED = {"shape", "device", "_type", "_format_version", "_class"}
_TD_CLASSES = {"tensordict:TensorDict"}
_TD_TYPES = {"<class 'tensordict._td.TensorDict'>"}
_LEAF_KEYS = {"device", "shape", "dtype", "is_nested"}


def _dtype(name: Any, where: Path) -> torch.dtype:
    dtype = getattr(torch, name[len("torch."):], None) if isinstance(name, str) and \
        name.startswith("torch.") else None
    if not isinstance(dtype, torch.dtype) or dtype.is_complex or dtype.itemsize == 0:
        raise DamagedCheckpoint(f"{where} refused: {name!r} is not a tensor dtype")
    return dtype


def _shape(value: Any, where: Path) -> list[int]:
    if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, int)
                                           or v < 0 for v in value):
        raise DamagedCheckpoint(f"{where} is damaged: shape {value!r} is not a list of sizes")
    return value


def _scan_rows(path: Path) -> tuple[list[int], dict[str, Any]]:
    """The layout under ``path`` (batch shape, key -> (file, dtype, shape) or sub-layout),
    checked: a plain TensorDict of plain tensors, each file the size its metadata says,
    nothing the layout does not declare."""
    meta_file = path / "meta.json"
    meta = _read_json(meta_file)
    if not isinstance(meta, dict) or meta.get("_class", "tensordict:TensorDict") not in \
            _TD_CLASSES or meta.get("_type") not in _TD_TYPES:
        kind = meta.get("_type") if isinstance(meta, dict) else type(meta).__name__
        raise DamagedCheckpoint(f"{meta_file} refused: a {kind}, not a plain TensorDict of "
                                "tensors")
    batch = _shape(meta.get("shape"), meta_file)
    entries: dict[str, Any] = {}
    expected = {"meta.json"}
    for key, leaf in meta.items():
        if key in _RESERVED:
            continue
        if not isinstance(key, str) or not key or "/" in key or key in (".", "..") or \
                not isinstance(leaf, dict):
            raise DamagedCheckpoint(f"{meta_file} refused: entry {key!r}")
        if leaf == {"type": "TensorDict"}:
            sub = path / key
            if sub.is_symlink() or not sub.is_dir():
                raise DamagedCheckpoint(f"{sub} is missing (declared in {meta_file})")
            entries[key] = _scan_rows(sub)
            expected.add(key)
            continue
        if set(leaf) - _LEAF_KEYS or "dtype" not in leaf or leaf.get("is_nested"):
            raise DamagedCheckpoint(f"{meta_file} refused: entry {key!r} is not a plain "
                                    f"tensor ({leaf})")
        dtype = _dtype(leaf["dtype"], meta_file)
        shape = _shape(leaf.get("shape"), meta_file)
        f = path / f"{key}.memmap"
        if f.is_symlink() or not f.is_file():
            raise DamagedCheckpoint(f"{f} is missing or not a plain file (declared in "
                                    f"{meta_file})")
        want = math.prod(shape) * dtype.itemsize
        if f.stat().st_size != want:
            raise DamagedCheckpoint(f"{f} is damaged: {f.stat().st_size} bytes, its metadata "
                                    f"says {want} ({leaf['dtype']} {shape})")
        entries[key] = (f, dtype, shape)
        expected.add(f.name)
    for f in path.iterdir():
        if f.name not in expected:
            raise DamagedCheckpoint(f"{f} refused: not part of the replay rows' layout")
    return batch, entries


def _read_rows(layout: tuple[list[int], dict[str, Any]]) -> TensorDict:
    batch, entries = layout
    out = {}
    for key, entry in entries.items():
        if isinstance(entry, tuple) and len(entry) == 3 and isinstance(entry[0], Path):
            f, dtype, shape = entry
            raw = torch.from_numpy(np.fromfile(f, dtype=np.uint8))  # a copy: read-only use
            out[key] = raw.view(dtype).reshape(shape)
        else:
            out[key] = _read_rows(entry)
    return TensorDict(out, batch_size=batch)


def check_buffer(path: Path) -> None:
    """A checkpoint's ``buffer/`` holds a writer position and plain tensor rows only."""
    if path.is_symlink() or not path.is_dir():
        raise DamagedCheckpoint(f"{path} is missing: this checkpoint has no replay buffer "
                                "(a copy logged to MLflow? resume from the local checkpoint)")
    for f in path.iterdir():
        if f.name not in (WRITER, "rows"):
            raise DamagedCheckpoint(f"{f} refused: a checkpoint's buffer holds only "
                                    f"{WRITER} and rows/ (tensors and JSON)")
    writer = _read_json(path / WRITER)
    if not isinstance(writer, dict) or any(isinstance(v, bool) or not isinstance(v, int)
                                           for v in writer.values()):
        raise DamagedCheckpoint(f"{path / WRITER} is damaged: not a map of integers")
    if (path / "rows").exists():
        _scan_rows(path / "rows")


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
        (path / WRITER).write_text(json.dumps(self.writer))

    @classmethod
    def load(cls, path: Path) -> "BufferSnapshot":
        """Read back what :meth:`dump` wrote: plain tensors and JSON, checked against their
        metadata, read into memory (the files are never mapped, so never written)."""
        path = Path(path)
        check_buffer(path)
        rows = _read_rows(_scan_rows(path / "rows")) if (path / "rows").exists() else None
        return cls(rows, _read_json(path / WRITER))

    def restore(self, buffer) -> None:
        """Refill an empty ``buffer``: the same rows in the same slots, the same cursor."""
        if self.rows is not None:
            buffer.extend(self.rows)
        buffer._writer.load_state_dict(self.writer)


def load_buffer(buffer, path: Path) -> None:
    """Refill an empty ``buffer`` from a checkpoint's ``buffer/`` (no other format: TorchRL's
    own ``dumps`` layout unpickles files, so it is refused)."""
    BufferSnapshot.load(Path(path)).restore(buffer)


# --------------------------------------------------------------------------- checkpoints
def _is_checkpoint(path: Path) -> bool:
    return any((path / name).exists() for name in (META, STATE, MANIFEST))


def _open(path: Path, *, buffer: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(state, meta)`` of one checkpoint directory, every file it holds checked."""
    if buffer or (path / BUFFER).exists():
        check_buffer(path / BUFFER)  # first: a file that has no business there is named
    check_manifest(path)
    meta = _read_json(path / META)
    if not isinstance(meta, dict) or not {"config", "counters"} <= set(meta):
        raise DamagedCheckpoint(f"{path / META} is damaged: no config or counters")
    state = _load_state(path / STATE)
    if not isinstance(state, dict) or "loss" not in state:
        raise DamagedCheckpoint(f"{path / STATE} is damaged: no network state")
    return state, meta


def checkpoint_steps(root: Path) -> list[Path]:
    """A run's checkpoint directories under ``root``, newest first (intact or not)."""
    return sorted((p for p in Path(root).glob("step_*") if p.is_dir()), reverse=True)


def _candidates(path: Path) -> list[Path]:
    return [path] if _is_checkpoint(path) else checkpoint_steps(path)


def _load(path: str | Path, label: str, buffer: bool):
    path = Path(path)
    candidates = _candidates(path)
    if not candidates:
        raise ConfigError(f"{label} holds no checkpoint (no {META} found)")
    explicit = candidates == [path]
    damaged = []
    for candidate in candidates:
        try:
            state, meta = _open(candidate, buffer=buffer)
        except DamagedCheckpoint as err:
            if explicit:
                raise DamagedCheckpoint(f"{label}: {err}") from None
            damaged.append(str(err))
            continue
        if damaged:
            print(f"warning: {label}: skipped {len(damaged)} damaged checkpoint(s) "
                  f"({'; '.join(damaged)}); using {candidate.name}", file=sys.stderr)
        return state, meta, candidate
    raise DamagedCheckpoint(f"{label}: every checkpoint is damaged ({damaged[0]})")


def resolve_checkpoint(path: str | Path, key: str = "resume") -> Path:
    """A checkpoint directory (checked intact), or a run's checkpoint root (its newest
    intact checkpoint)."""
    return _load(path, f"{key}={str(path)!r}", buffer=True)[2]


def load_checkpoint(path: str | Path, key: str = "resume", *, buffer: bool = True,
                    label: str | None = None) -> tuple[dict[str, Any], dict[str, Any], Path]:
    """``(state, meta, directory)``; ``buffer``: the checkpoint must hold a replay buffer
    (to resume from; the copies logged to MLflow do not). Errors name ``label`` (default:
    ``key=path``), what the user gave."""
    return _load(path, label or f"{key}={str(path)!r}", buffer)


def load_user_policy(path: str | Path, key: str = "checkpoint", label: str | None = None):
    """The trained user actor of a checkpoint (deterministic, no exploration) and its config.

    Networks are rebuilt from the stored config and filled from tensors only. A checkpoint
    whose parameters are not all finite (a diverged run) is refused.
    """


    label = label or f"{key}={str(path)!r}"
    state, meta, where = load_checkpoint(path, buffer=False, label=label)
    bad = non_finite(state["loss"])
    if bad:
        raise ConfigError(f"{label}: {where.name} holds non-finite network parameters "
                          f"({bad[0]}{' and others' if len(bad) > 1 else ''}): the run diverged; "
                          "nothing to evaluate")
    cfg = OmegaConf.create(meta["config"])
    algo = get_algorithm(cfg.algo.name)
    env = make_env(cfg.env.name, adversary_force=algo.uses_force, init_tracker=False,
                   body=cfg.env.get("body"), arm_joints=cfg.env.get("arm_joints"))
    parts = algo.build(cfg, env)
    env.close()
    wanted = {f"user_actor_params.{k}" for k in parts.user_actor.state_dict()}
    missing = sorted(wanted - set(state["loss"]))
    if missing:
        raise ConfigError(f"{label}: {where.name} holds no user actor for {cfg.algo.name} "
                          f"(missing {missing[0]}{' and others' if len(missing) > 1 else ''})")
    parts.loss.load_state_dict(state["loss"])
    parts.user_actor.eval()
    return parts.user_actor, meta


def non_finite(tensors: dict[str, Any]) -> list[str]:
    """Names of the floating-point tensors in ``tensors`` holding a NaN or infinity."""
    return [k for k, v in tensors.items() if isinstance(v, torch.Tensor)
            and v.is_floating_point() and not bool(torch.isfinite(v).all())]
