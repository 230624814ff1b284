"""Writing a results bundle's files (the layout of ``docs/bundle.md``): the parquet
options, the manifest rebuilt from the run directories, a run's ``run.json`` without the
machine's paths, whole run directories swapped in, the bundle's lock and the sweep of what a
killed writer left. Below everything that fills a bundle (``bundle``'s export from MLflow,
its attack and calibration, ``replay``), as :mod:`mmddpg_rl.bundle_format` is below
everything that reads one.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pandas as pd

from .bundle_format import (ACTOR, CALIBRATION, FORMAT, MANIFEST, METRICS, RUN_FILE, TEMP,
                            VERSION, BundledRun, read_manifest, scan_runs)
from .config import PROJECT_ROOT
from .errors import ConfigError, bad_value
from .evaluation.attack import OUTPUT_TABLES
from .files import atomic_path, atomic_write_text, remove
from .provenance import environment
from .run_tags import ATTACK_TAG

#: parquet, zstd: float64 kept exactly, about half the size of gzipped CSV
PARQUET = {"compression": "zstd", "index": False}
#: metric histories: steps and timestamps delta-encoded (a third smaller than plain)
METRIC_PARQUET = {**PARQUET, "use_dictionary": ["key"],
                  "column_encoding": {"step": "DELTA_BINARY_PACKED",
                                      "timestamp": "DELTA_BINARY_PACKED"}}

LAYOUT = {
    MANIFEST: "format, version, study, this layout, one entry per run",
    "runs/<env>/<algo>/seed<seed>/" + RUN_FILE: (
        "run_id, experiment, status, start/end time (ms), tags, params, commit and where it "
        "came from, the resolved training config, the training counters, exported_at"),
    "runs/<env>/<algo>/seed<seed>/<protocol>.parquet": (
        "the run's eval/<protocol>.csv: one row per configuration (configuration columns, "
        "mean_cost, std_cost, episodes)"),
    "runs/<env>/<algo>/seed<seed>/<protocol>_episodes.parquet": (
        "the run's eval/<protocol>_episodes.csv: one row per evaluation episode"),
    "runs/<env>/<algo>/seed<seed>/" + METRICS: (
        "every metric history of the run: key, step, timestamp (ms), value"),
    "runs/<env>/<algo>/seed<seed>/" + ACTOR: (
        "the final user actor's state dict (tensors only; torch.load(weights_only=True))"),
    "runs/<env>/<algo>/seed<seed>/" + CALIBRATION: (
        "the final user actor on SPEC §6's reference episodes (nominal, no force, reset "
        "seeds 10000 + i, the episodes of SB3 DDPG's numbers): episode, reset_seed, "
        "discounted_cost"),
    "runs/<env>/<algo>/seed<seed>/attack.parquet": (
        "only for a run evaluated on the attack protocol: its eval/attack.csv, one row per "
        "bound and condition (nominal, random, attacker): mean, std, std_attacker_seeds, rise"),
    "runs/<env>/<algo>/seed<seed>/attack_episodes.parquet": (
        "with attack.parquet: eval/attack_episodes.csv, one row per evaluation episode"),
    "runs/<env>/<algo>/seed<seed>/attack_training.parquet": (
        "with attack.parquet: eval/attack_training.csv, each attacker's training episodes"),
}


def default_bundle_dir(study: str) -> Path:
    return PROJECT_ROOT / "results" / study


def run_dir(bundle: Path, env: str, algo: str, seed: int) -> Path:
    return Path(bundle) / "runs" / env / algo / f"seed{int(seed)}"


@contextmanager
def bundle_lock(bundle: Path):
    """An exclusive lock on the bundle directory (no lock file to commit): held while a
    process rewrites the manifest or sweeps what a dead writer left."""
    fd = os.open(bundle, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def write_manifest(bundle: Path, study: str) -> dict:
    """Rebuild ``manifest.json`` from the run directories (no timestamps: a re-export that
    changes nothing leaves it byte-identical). Under ``bundle_lock``: two study processes
    exporting their batches at once must not write back a stale list."""
    with bundle_lock(Path(bundle)):
        return _write_manifest(Path(bundle), study)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_temporaries(bundle: Path) -> list[Path]:
    """Remove what export, attack or calibrate left mid-write (``.seedN.<pid>.tmp`` and
    ``.old`` directories, ``.<file>.<pid>.tmp`` files) when the process that wrote it is gone
    (an error, SIGKILL). Under ``bundle_lock``; returns what was removed."""
    runs = Path(bundle) / "runs"
    gone = []
    if not runs.is_dir() or runs.is_symlink():
        return gone
    with bundle_lock(Path(bundle)):
        for path in list(runs.glob("*/*/.*")) + list(runs.glob("*/*/seed*/.*")):
            m = TEMP.fullmatch(path.name)
            if m is None or _alive(int(m.group(3))) and int(m.group(3)) != os.getpid():
                continue
            remove(path)
            gone.append(path)
    return gone


def _manifest_entry(run: BundledRun) -> dict:
    r = run.info
    entry = {"env": r["env"], "algo": r["algo"], "seed": r["seed"], "run_id": r["run_id"],
             "path": run_dir(Path("."), r["env"], r["algo"], r["seed"]).as_posix(),
             "commit": r["commit"], "total_steps": r["params"].get("total_steps"),
             "eval_episodes": r["tags"].get("eval_episodes")}
    files = [f"{stem}.parquet" for stem in OUTPUT_TABLES if run.has(f"{stem}.parquet")]
    if files:  # only then: a bundle without attack results keeps its manifest
        entry["attack"] = {"files": files, "settings": r["tags"].get(ATTACK_TAG)}
    if run.has(CALIBRATION):
        entry["calibration"] = CALIBRATION
    return entry


def _write_manifest(bundle: Path, study: str) -> dict:
    manifest = {
        "format": FORMAT, "version": VERSION, "study": study, "layout": LAYOUT,
        "lower_is_better": "every cost is a discounted cost (sum of 0.99^k c): lower is better",
        # who wrote this manifest last (versions and CPU, no paths, no time: a rewrite by
        # the same setup is byte-identical)
        "written_with": environment(),
        "runs": [_manifest_entry(r) for r in scan_runs(bundle)],
    }
    atomic_write(bundle / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    return manifest


def atomic_write(path: Path, text: str) -> None:
    try:
        atomic_write_text(path, text)
    except OSError as exc:
        raise disk_error(exc, path, f"{path.name} is as it was") from None


def disk_error(exc: OSError, path: Path, kept: str) -> ConfigError:
    """An ``OSError`` while writing ``path`` (disk full, read-only, permissions) in one line:
    the path, the reason and what was kept."""
    why = exc.strerror or str(exc) or type(exc).__name__
    return ConfigError(f"cannot write {getattr(exc, 'filename', None) or path}: {why}; {kept}")


def check_study(bundle: Path, study: str) -> None:
    if os.path.lexists(bundle / MANIFEST):
        have = read_manifest(bundle)["study"]
        if have != study:
            raise bad_value("study", study, f"the study of bundle {bundle}, {have!r} "
                            "(one bundle holds one study)")


#: what a run records of the machine it ran on: its store, its checkpoint directory, the
#: checkpoints it resumed from (absolute paths, of no use elsewhere): never published
PRIVATE_KEYS = ("checkpoint_dir", "mlflow.tracking_uri", "resume")
_PRIVATE_TOP = ("exported_from",)


def public_info(info: dict) -> dict:
    """``info`` (a ``run.json``) without the machine's paths (``PRIVATE_KEYS`` in its tags,
    params and config; where it was exported from). Numbers are untouched."""
    out = {k: v for k, v in info.items() if k not in _PRIVATE_TOP}
    for key in ("tags", "params"):
        if isinstance(out.get(key), dict):
            out[key] = {k: v for k, v in out[key].items() if k not in PRIVATE_KEYS}
    cfg = out.get("config")
    if isinstance(cfg, dict):
        cfg = {k: v for k, v in cfg.items() if k not in PRIVATE_KEYS}
        if isinstance(cfg.get("mlflow"), dict):
            cfg["mlflow"] = {k: v for k, v in cfg["mlflow"].items() if k != "tracking_uri"}
        out["config"] = cfg
    return out


def atomic_parquet(frame: pd.DataFrame, path: Path, options: dict = PARQUET) -> None:
    try:
        with atomic_path(path) as tmp:
            frame.to_parquet(tmp, **options)
    except OSError as exc:
        raise disk_error(exc, path, f"{path.name} is as it was") from None


def write_run_info(directory: Path, info: dict) -> None:
    """``run.json`` of a run directory being written, as export writes it (sorted keys,
    without the machine's paths: ``public_info``)."""
    (directory / RUN_FILE).write_text(json.dumps(public_info(info), indent=1, sort_keys=True)
                                       + "\n")


@contextmanager
def rewritten(dst: Path) -> Iterator[Path]:
    """A copy of run directory ``dst`` to change, swapped in as a whole when the block ends:
    a kill leaves the old directory or the new one, never half of either (a copy left by a
    kill is swept under the bundle's lock)."""
    with atomic_path(dst) as tmp:
        shutil.copytree(dst, tmp, symlinks=True)
        yield tmp


__all__ = ["LAYOUT", "METRIC_PARQUET", "PARQUET", "PRIVATE_KEYS", "atomic_parquet",
           "atomic_write", "bundle_lock", "check_study", "default_bundle_dir", "disk_error",
           "public_info", "rewritten", "run_dir", "sweep_temporaries", "write_manifest",
           "write_run_info"]
