"""Reading a results bundle as input from strangers (issue 35): the one reader every command
that reads a bundle goes through (report, claims, import, calibrate, attack, the study, the
notebook, ``load_user_actor``).

A bundle travels in git, and git keeps symbolic links, so nothing in it is trusted:

- its runs are found from the directory layout alone (``runs/<env>/<algo>/seed<k>/``, ``k``
  written without leading zeros); env, algo and seed come from the path and must agree with
  ``run.json``; a directory of another name, a second run with the same run id, an env this
  code does not know is an error;
- every file is opened without following links (``O_NOFOLLOW``, and every directory on the
  way checked with ``lstat``), must be a regular file of a name the layout declares, and is
  read up to a size limit (a ``run.json`` linked to ``/dev/zero`` is refused, not read);
- ``run.json`` and ``manifest.json`` are checked for their keys and types;
- every table is checked for its columns, their types and finite numbers before anything
  uses it (a NaN cost would otherwise decide a claim by a NaN comparison).

Every refusal is one line naming the file and what is allowed (:class:`BadBundle`, a
``ConfigError``: the recipes print it without a traceback).
"""

from __future__ import annotations

import io
import json
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .envs import TASKS
from .errors import ConfigError
from .evaluation import PROTOCOLS, config_columns

FORMAT = "mmddpg_rl.bundle"
VERSION = 1
MANIFEST = "manifest.json"
RUN_FILE = "run.json"
METRICS = "metrics.parquet"
ACTOR = "user_actor.pt"
CALIBRATION = "calibration_episodes.parquet"
#: the record of the bundle's re-evaluations (``replay.reevaluate``)
REEVALUATED = "reevaluated.json"
#: a paper run's run.json is ~5 kB and the paper's manifest ~60 kB: far above both, far
#: below what would hurt
MAX_JSON = 8 << 20
#: the largest table of the paper study is ~0.3 MB; a metric history of a long run a few MB
MAX_TABLE = 512 << 20
MAX_ACTOR = 256 << 20

SEED_DIR = re.compile(r"seed(0|[1-9][0-9]{0,8})")
NAME = re.compile(r"[a-z0-9_]{1,64}")
RUN_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
#: what export, attack and calibrate leave while they write (``.<name>.<pid>.tmp|old``):
#: skipped by the reader, swept by the next export under the bundle's lock
TEMP = re.compile(r"\.(seed[0-9]+|[a-z_]+\.(parquet|json))\.([0-9]+)\.(tmp|old)")

_FLOAT, _INT, _STR = "float", "int", "str"
_FIXED_TABLES = {
    "attack": {"condition": _STR, "bound": _FLOAT, "mean": _FLOAT, "std": _FLOAT,
               "std_attacker_seeds": _FLOAT, "rise": _FLOAT},
    "attack_episodes": {"attacker_seed": _INT, "condition": _STR, "episode": _INT,
                        "reset_seed": _INT, "cost": _FLOAT, "bound": _FLOAT},
    "attack_training": {"instance": _INT, "attacker_seed": _INT, "episode": _INT,
                        "step": _INT, "cost": _FLOAT, "bound": _FLOAT},
    "calibration_episodes": {"episode": _INT, "reset_seed": _INT, "discounted_cost": _FLOAT},
    "metrics": {"key": _STR, "step": _INT, "timestamp": _INT, "value": _FLOAT},
}
#: every file a run directory may hold
RUN_FILES = ({RUN_FILE, ACTOR} | {f"{k}.parquet" for k in _FIXED_TABLES}
             | {f"{p}{s}.parquet" for p in PROTOCOLS for s in ("", "_episodes")})
_STATUSES = {"FINISHED", "FAILED", "KILLED", "RUNNING", "SCHEDULED"}


class BadBundle(ConfigError):
    """A bundle file that is not what the layout (docs/bundle.md) says it is."""


def _refuse(path: Path, why: str) -> BadBundle:
    return BadBundle(f"{path} refused: {why}")


# --------------------------------------------------------------------------- files
def _check_dir(path: Path) -> None:
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        raise _refuse(path, "missing") from None
    if stat.S_ISLNK(st.st_mode):
        raise _refuse(path, "a symbolic link (a bundle's files are read only as plain files "
                      "inside it)")
    if not stat.S_ISDIR(st.st_mode):
        raise _refuse(path, "not a directory")


def _check_root(root: Path) -> None:
    """The bundle directory itself is the user's choice (it may be a link they made);
    everything below it is the bundle's, and checked."""
    if not root.is_dir():
        raise ConfigError(f"bundle={str(root)!r} is not allowed: a results bundle directory "
                          "(not a directory)")


def read_bytes(path: str | Path, limit: int) -> bytes:
    """The bytes of the regular file ``path`` (its directory's links checked by the caller),
    opened without following a link and read at most ``limit`` bytes."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except FileNotFoundError:
        raise _refuse(path, "missing") from None
    except OSError as exc:  # ELOOP: the last component is a link
        if os.path.islink(path):
            raise _refuse(path, "a symbolic link (a bundle's files are read only as plain "
                          "files inside it)") from None
        raise _refuse(path, f"cannot be opened ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _refuse(path, "not a regular file")
        if st.st_size > limit:
            raise _refuse(path, f"{st.st_size} bytes, more than the {limit} allowed")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(limit + 1)
    finally:
        os.close(fd)
    if len(data) > limit:  # grew while read
        raise _refuse(path, f"more than the {limit} bytes allowed")
    return data


def read_json(path: str | Path, limit: int = MAX_JSON) -> Any:
    path = Path(path)
    try:
        return json.loads(read_bytes(path, limit).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise _refuse(path, f"not valid JSON ({str(exc).splitlines()[0]})") from None


# --------------------------------------------------------------------------- tables
def table_kind(name: str) -> str:
    """``disturbance``, ``mismatch_episodes``, ``metrics``, ... of a run's parquet file."""
    return name[:-len(".parquet")]


def _columns(kind: str, env: str) -> dict[str, str]:
    if kind in _FIXED_TABLES:
        return _FIXED_TABLES[kind]
    episodes = "episodes" if kind.endswith("_episodes") else ""
    protocol = kind[:-len("_episodes")] if episodes else kind  # mass_friction has a "_"
    if protocol not in PROTOCOLS:
        raise ConfigError(f"no table kind {kind!r}")
    cols = {c: _FLOAT for c in config_columns(env, protocol)}
    if episodes:
        return {**cols, "config": _INT, "episode": _INT, "reset_seed": _INT,
                "discounted_cost": _FLOAT}
    return {**cols, "mean_cost": _FLOAT, "std_cost": _FLOAT, "episodes": _INT}


def check_table(frame: pd.DataFrame, kind: str, env: str, where: Path) -> pd.DataFrame:
    """``frame`` has ``kind``'s columns with their types, and only finite numbers."""
    want = _columns(kind, env)
    missing = [c for c in want if c not in frame.columns]
    if missing:
        raise _refuse(where, f"lacks columns {missing} (a {kind} table has {list(want)})")
    for col in frame.columns:
        s = frame[col]
        kind_of = want.get(col)
        numeric = pd.api.types.is_numeric_dtype(s) and not pd.api.types.is_bool_dtype(s)
        if kind_of == _STR or (kind_of is None and not numeric):
            if not _all_text(s):
                raise _refuse(where, f"column {col!r} is {s.dtype}, not text")
            continue
        if not numeric or (kind_of == _INT and not pd.api.types.is_integer_dtype(s)):
            raise _refuse(where, f"column {col!r} is {s.dtype}, not "
                          f"{'an integer' if kind_of == _INT else 'a number'} column")
        values = s.to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.argmax(bad))
            raise _refuse(where, f"column {col!r} holds {int(bad.sum())} non-finite values "
                          f"(row {i}: {values[i]}); a bundle holds finite numbers only")
    return frame


def _all_text(s: pd.Series) -> bool:
    """Every value of ``s`` is a ``str`` (no missing value). Asked of a whole column at once:
    a loop over a bundle's ~750,000 text cells took ~2.5 s of every load."""
    if isinstance(s.dtype, pd.StringDtype):  # its values are str or missing
        return not bool(s.isna().any())
    if pd.api.types.is_object_dtype(s):
        return not len(s) or pd.api.types.infer_dtype(s, skipna=False) == "string"
    return pd.api.types.is_string_dtype(s) and all(isinstance(v, str) for v in s)  # categorical


def read_table(path: str | Path, env: str, kind: str | None = None) -> pd.DataFrame:
    """One of a run's parquet tables, read as a plain file and checked (``check_table``);
    ``kind`` defaults to the file's stem."""
    path = Path(path)
    kind = kind or table_kind(path.name)
    data = read_bytes(path, MAX_TABLE)
    try:
        frame = pd.read_parquet(io.BytesIO(data))
    except Exception as exc:  # pyarrow raises several types for a damaged file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise _refuse(path, f"not a readable parquet table ({first})") from None
    return check_table(frame, kind, env, path)


# --------------------------------------------------------------------------- run.json
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_str_map(v) -> bool:
    return isinstance(v, dict) and all(isinstance(k, str) and isinstance(x, str)
                                       for k, x in v.items())


_RUN_KEYS = {  # key -> (test, what it must be)
    "env": (lambda v: isinstance(v, str), "a text"),
    "algo": (lambda v: isinstance(v, str), "a text"),
    "seed": (_is_int, "an integer"),
    "run_id": (lambda v: isinstance(v, str) and RUN_ID.fullmatch(v), "an MLflow run id"),
    "experiment": (lambda v: isinstance(v, str), "a text"),
    "status": (lambda v: v in _STATUSES, f"one of {sorted(_STATUSES)}"),
    "start_time": (_is_int, "an integer (ms)"),
    "end_time": (lambda v: v is None or _is_int(v), "an integer (ms) or null"),
    "tags": (is_str_map, "a map of texts"),
    "params": (is_str_map, "a map of texts"),
    "commit": (lambda v: isinstance(v, str), "a text"),
    "config": (lambda v: isinstance(v, dict), "a map"),
    "counters": (lambda v: isinstance(v, dict) and _is_int(v.get("step")),
                 "a map with an integer step"),
}


def check_run_info(info: Any, where: Path, env: str, algo: str, seed: int) -> dict:
    if not isinstance(info, dict):
        raise _refuse(where, f"a {type(info).__name__}, not a map")
    for key, (ok, what) in _RUN_KEYS.items():
        if key not in info:
            raise _refuse(where, f"no {key!r}")
        if not ok(info[key]):
            raise _refuse(where, f"{key}={info[key]!r} is not {what}")
    for key in ("run_name",):
        if info.get(key) is not None and not isinstance(info[key], str):
            raise _refuse(where, f"{key}={info[key]!r} is not a text")
    for key in ("eval_summary",):
        if info.get(key) is not None and not isinstance(info[key], dict):
            raise _refuse(where, f"{key}={info[key]!r} is not a map")
    if "versions" in info and not is_str_map(info["versions"]):
        raise _refuse(where, f"versions={info['versions']!r} is not a map of texts")
    said = (info["env"], info["algo"], info["seed"])
    if said != (env, algo, seed):
        raise _refuse(where, f"it says env={said[0]!r} algo={said[1]!r} seed={said[2]!r}, "
                      f"its directory runs/{env}/{algo}/seed{seed} (the layout decides)")
    return info


# --------------------------------------------------------------------------- the runs
@dataclass(frozen=True)
class BundledRun:
    """One run directory of a bundle, found by the layout, its ``run.json`` checked."""

    env: str
    algo: str
    seed: int
    path: Path
    info: dict
    files: frozenset

    @property
    def name(self) -> str:
        return f"{self.env}/{self.algo}/seed{self.seed}"

    def has(self, name: str) -> bool:
        return name in self.files

    def table(self, name: str) -> pd.DataFrame:
        """The run's table ``name`` (``metrics.parquet``, ...), read and checked."""
        if name not in self.files:
            raise _refuse(self.path / name, "missing")
        return read_table(self.path / name, self.env)

    def check_tables(self) -> None:
        """Every table of the run readable and checked (import validates before writing)."""
        for name in sorted(self.files - {RUN_FILE, ACTOR}):
            self.table(name)

    def actor_bytes(self) -> bytes:
        if ACTOR not in self.files:
            raise _refuse(self.path / ACTOR, "missing")
        return read_bytes(self.path / ACTOR, MAX_ACTOR)


def _entries(path: Path) -> list[os.DirEntry]:
    try:
        with os.scandir(path) as it:
            return sorted(it, key=lambda e: e.name)
    except OSError as exc:
        raise _refuse(path, f"cannot be listed ({exc.strerror})") from None


def _layout_dir(entry: os.DirEntry, pattern: re.Pattern, what: str) -> None:
    path = Path(entry.path)
    if entry.is_symlink():
        raise _refuse(path, "a symbolic link (a bundle's files are read only as plain files "
                      "inside it)")
    if not entry.is_dir(follow_symlinks=False):
        raise _refuse(path, f"not a directory (the layout: {what})")
    if not pattern.fullmatch(entry.name):
        raise _refuse(path, f"not a run directory of the layout ({what})")


def scan_runs(bundle: str | Path) -> list[BundledRun]:
    """Every run of ``bundle`` (env, algo, seed order), found and checked as the module
    docstring says; none when it has no ``runs/``."""
    root = Path(bundle)
    _check_root(root)
    runs_dir = root / "runs"
    if not os.path.lexists(runs_dir):
        return []
    _check_dir(runs_dir)
    out: list[BundledRun] = []
    ids: dict[str, str] = {}
    for env in _entries(runs_dir):
        _layout_dir(env, NAME, "runs/<env>/<algo>/seed<k>, names in lower case")
        if env.name not in TASKS:
            raise _refuse(Path(env.path), f"env {env.name!r} is not a task of this code "
                          f"({sorted(TASKS)})")
        for algo in _entries(Path(env.path)):
            _layout_dir(algo, NAME, "runs/<env>/<algo>/seed<k>, names in lower case")
            for seed in _entries(Path(algo.path)):
                if TEMP.fullmatch(seed.name):
                    continue  # a write in progress (or left by a crash): not a run
                _layout_dir(seed, SEED_DIR, "seed<k>, k = 0, 1, ... without leading zeros")
                run = open_run(Path(seed.path), env.name, algo.name, int(seed.name[4:]))
                other = ids.setdefault(run.info["run_id"], run.name)
                if other != run.name:
                    raise _refuse(run.path / RUN_FILE, f"run_id {run.info['run_id']} is also "
                                  f"the run of runs/{other} (one directory per run)")
                out.append(run)
    return sorted(out, key=lambda r: (r.env, r.algo, r.seed))


def open_run(path: Path, env: str, algo: str, seed: int) -> BundledRun:
    """The run directory ``path`` of ``env/algo/seed<seed>``, its files and ``run.json``
    checked (``scan_runs`` finds them; export checks the one it is writing)."""
    files = set()
    for f in _entries(path):
        if TEMP.fullmatch(f.name):
            continue
        if f.is_symlink():
            raise _refuse(Path(f.path), "a symbolic link (a bundle's files are read only as "
                          "plain files inside it)")
        if not f.is_file(follow_symlinks=False):
            raise _refuse(Path(f.path), "not a regular file")
        if f.name not in RUN_FILES:
            raise _refuse(Path(f.path), "not a file of a bundle's run (docs/bundle.md: "
                          f"{sorted(RUN_FILES)})")
        files.add(f.name)
    if RUN_FILE not in files:
        raise _refuse(path / RUN_FILE, "missing (every run directory has one)")
    info = check_run_info(read_json(path / RUN_FILE), path / RUN_FILE, env, algo, seed)
    protocols = sorted(set((info["tags"].get("eval_protocols") or "").split(","))
                       & set(PROTOCOLS))
    for needed in [METRICS, *(f"{p}.parquet" for p in protocols)]:
        if needed not in files:  # a run silently dropping out of a protocol would bias it
            raise _refuse(path / needed, "missing (its run.json says the run was evaluated "
                          f"on {protocols})")
    return BundledRun(env, algo, seed, path, info, frozenset(files))


def find_run(bundle: str | Path, env: str, algo: str, seed: int) -> BundledRun:
    """The run ``env/algo/seed<seed>`` of ``bundle``, checked; a clear error naming the runs
    it has otherwise."""
    runs = scan_runs(bundle)
    for r in runs:
        if (r.env, r.algo, r.seed) == (env, algo, seed):
            return r
    raise ConfigError(f"run={env}/{algo}/seed{seed!r} is not allowed: a run of bundle "
                      f"{bundle}: {[r.name for r in runs]}")


def read_runs(bundle: str | Path) -> list[dict]:
    """Every bundled run's ``run.json`` (env, algo, seed order), found by the layout and
    checked (``scan_runs``)."""
    return [r.info for r in scan_runs(bundle)]


def versions_of(bundle: str | Path) -> dict:
    """What the bundle records of the installs that made it: ``trained`` (each distinct
    ``versions`` of its runs' ``run.json``, with the runs; runs that record none are under
    ``"not recorded"``) and ``reevaluated`` (the entries of ``reevaluated.json``)."""
    root = Path(bundle)
    trained: dict[str, list[str]] = {}
    for r in read_runs(root):
        v = r.get("versions")
        key = (", ".join(f"{k} {v[k]}" for k in v) if isinstance(v, dict) and v
               else "not recorded")
        trained.setdefault(key, []).append(f"{r['env']}/{r['algo']}/seed{r['seed']}")
    path = root / REEVALUATED
    reeval = read_json(path)["entries"] if os.path.lexists(path) else []
    return {"trained": trained, "reevaluated": reeval}


# --------------------------------------------------------------------------- manifest
def read_manifest(bundle: str | Path) -> dict:
    """``manifest.json`` of ``bundle``, checked; a clear error if it is not a bundle of this
    format."""
    root = Path(bundle)
    path = root / MANIFEST
    if not os.path.lexists(path):
        raise ConfigError(f"bundle={str(bundle)!r} is not allowed: a results bundle directory "
                          f"(no {MANIFEST} in it)")
    _check_root(root)
    manifest = read_json(path)
    if not isinstance(manifest, dict):
        raise _refuse(path, f"a {type(manifest).__name__}, not a bundle manifest")
    if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise ConfigError(f"bundle={str(bundle)!r} is not allowed: a bundle of format "
                          f"{FORMAT!r} version {VERSION} (its manifest says "
                          f"{manifest.get('format')!r} {manifest.get('version')!r})")
    study = manifest.get("study")
    if not isinstance(study, str) or not study or "'" in study or '"' in study:
        raise _refuse(path, f"study={study!r} is not a study name")
    if not isinstance(manifest.get("runs", []), list):
        raise _refuse(path, "its runs are not a list")
    return manifest
